"""MeshCNN's own metric beside the per-face one, cross-validated on the COSEG train split.

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python bench/bench_meshcnn_metric.py \
        [--folds runs/coseg/ft/fold0/model.safetensors ...] [--sets Vases Chairs Aliens] [--smoothness 5] \
        [--hard] [--workers 2]

MeshCNN scores edges: an edge is right where its soft labels (`.seseg`) accept the predicted label, weighted
by edge area (`metrics.meshcnn_edge_accuracy`). Its `.seseg` files are not in ../shared, so this bench
writes each COSEG set of ../shared/data/coseg in MeshCNN's layout into a temporary folder (`coseg_<set>/train`,
`seg`, `sseg`) from the face labels: an edge's `.eseg` id is that of the first triangle reaching it, and its
soft labels accept the ids of both its triangles (``--hard``: only its `.eseg` id, MeshCNN's metric against
hard labels). MeshCNN's own soft labels are made otherwise (they may accept more labels near a boundary),
and its `.eseg` files came first (../shared's face labels were made from them), so the edge figures here
approximate what its test would give.

Each shape is scored by the fold model that did not see it (`sfcn eval --folds 4` on the written sets: the
folds of `sfcn train --folds 4 --seed 0` over the same sets, as the fold models were trained; checked
against ../shared's folds and against each fold model's list of training shapes), with the graph-cut
smoothness given (the bundled COSEG model's, 5, chosen on the folds). Printed per set: the per-face and
MeshCNN's edge accuracy, network and after the cut. The per-face figures are against the face labels read
back from the written `.eseg` (`edge_labels.face_labels`), which differ from ../shared's on a few boundary
triangles; printed beside them, the share of triangles where they differ.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sfcn_core import datasets, edge_labels, evaluate  # noqa: E402
from sfcn_core.labels import read_labels  # noqa: E402
from sfcn_core.pipeline import load_models  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

COSEG = ROOT.parent / "shared" / "data" / "coseg"
MESHCNN_NAME = {v: k for k, v in datasets.MESHCNN_SET_NAMES.items()}


def write_set(root: Path, category: str, hard: bool = False) -> Path:
    """../shared's COSEG ``category`` as MeshCNN's layout under ``root``, every shape in train/."""
    out = root / MESHCNN_NAME[category]
    for folder in ("train", "seg", "sseg"):
        (out / folder).mkdir(parents=True)
    shapes = datasets.discover(COSEG / category)
    n_labels = max(len(s.label_names) for s in shapes)
    for shape in shapes:
        mesh = load_mesh(shape.mesh_path)
        truth = read_labels(shape.label_path, mesh, seg_base=shape.seg_base).labels
        edges = edge_labels.meshcnn_edges(mesh)
        (out / "train" / shape.mesh_path.name).symlink_to(shape.mesh_path.resolve())
        first = truth[edges.edge_faces[:, 0]]
        np.savetxt(out / "seg" / f"{shape.shape_id}.eseg", first + 1, fmt="%d")  # COSEG's 1-based ids
        soft = np.zeros((edges.n_edges, n_labels))
        soft[np.arange(edges.n_edges), first] = 1
        two = (edges.edge_faces[:, 1] >= 0) & (not hard)
        soft[np.flatnonzero(two), truth[edges.edge_faces[two, 1]]] = 1
        np.savetxt(out / "sseg" / f"{shape.shape_id}.seseg", soft, fmt="%d")
    (out / "classes.txt").write_text("".join(f"{k + 1}\n" for k in range(n_labels)))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--folds", nargs="+", default=[str(ROOT / f"runs/coseg/ft/fold{i}/model.safetensors")
                                                       for i in range(4)])
    parser.add_argument("--sets", nargs="+", default=["Vases", "Chairs", "Aliens"])
    parser.add_argument("--smoothness", type=float, default=5.0)
    parser.add_argument("--hard", action="store_true", help="soft labels that accept only the .eseg label")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    models = load_models(args.folds)
    keys = ("face_accuracy", "face_accuracy_graphcut", "edge_accuracy", "edge_accuracy_graphcut")
    print(f"{'set':8s} {'shapes':>6s}  " + "  ".join(f"{k:>22s}" for k in keys) + "  labels differ")
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        for category in args.sets:
            write_set(Path(tmp), category, args.hard)
        # kfold deals each category's shapes on from where the previous category stopped: the folds are the
        # fold models' own only when the same categories are folded together, as they were trained
        folds = evaluate.fold_shapes(tmp, None, len(models))
        own = evaluate.fold_shapes(COSEG, args.sets, len(models))
        assert [[(s.category, s.shape_id) for s in f] for f in folds] == \
            [[(s.category, s.shape_id) for s in f] for f in own], "the written sets' folds differ from ../shared's"
        for model, fold in zip(models, folds):
            trained = {Path(p).as_posix() for key in ("train_shapes", "val_shapes")
                       for p in model.metadata.get("training", {}).get(key, [])}
            seen = [s for s in fold if f"{s.category}/shapes/{s.mesh_path.name}" in trained]
            assert not seen, f"{model.path} trained on {len(seen)} of its held-out shapes, e.g. {seen[0].mesh_path}"
        differ = {c: float(np.mean([np.mean(read_labels(s.label_path, m := load_mesh(s.mesh_path)).labels
                                            != read_labels(COSEG / c / "gt" / f"{s.shape_id}.seg", m).labels)
                                    for f in folds for s in f if s.category == c])) for c in args.sets}
        report, _ = evaluate.cross_validate(folds, models, smoothness=args.smoothness, workers=args.workers)
        for category in args.sets:
            row = report["categories"][category]
            print(f"{category:8s} {row['shapes']:6d}  " + "  ".join(f"{row[k]:22.4f}" for k in keys)
                  + f"  {differ[category]:13.4f}", flush=True)
        print(f"{time.perf_counter() - started:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
