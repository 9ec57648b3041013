"""A tiny real SFCN trained once per test session on two sample meshes (Human, Plier), shared by the
pipeline, evaluation and command-line tests; and the small dataset folder it was trained on."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

SAMPLES = Path(__file__).resolve().parents[1] / "resources" / "samples"
TINY_SHAPES = {"Human": "human_9", "Plier": "plier_214"}
TINY_WORK_FACES = 2000


def tiny_dataset(root: Path) -> Path:
    """root/<Category>/<stem>.off + <stem>_labels.txt for the two samples (a PSB-layout folder)."""
    for category, stem in TINY_SHAPES.items():
        (root / category).mkdir(parents=True, exist_ok=True)
        for name in (f"{stem}.off", f"{stem}_labels.txt"):
            if not (root / category / name).exists():
                shutil.copy(SAMPLES / name, root / category / name)
    return root


def tiny_model_path() -> Path:
    """Train (once per session: the file lives in the session's isolated cache folder) a joint model of
    width 1/8 for 20 epochs on the two shapes; returns its model.safetensors."""
    import torch

    from sfcn_core.train import TrainConfig, train

    base = Path(os.environ["SFCN_CACHE_DIR"]) / "tiny_model"
    model = base / "run" / "model.safetensors"
    if model.exists():
        return model
    dataset = tiny_dataset(base / "data")
    threads = torch.get_num_threads()
    try:
        train(TrainConfig(dataset=str(dataset), out=str(base / "run"), epochs=20, width=0.125,
                          work_faces=TINY_WORK_FACES, val_fraction=0.0, pyramid_seeds=1, progress="none",
                          threads=2, seed=0))
    finally:
        torch.set_num_threads(threads)
    return model
