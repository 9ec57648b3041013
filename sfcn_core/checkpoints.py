"""The files of a training run in its ``out`` folder: saving an epoch, reading them back for ``--resume``.

  model.safetensors      the best checkpoint (by validation accuracy; the last epoch without validation)
  last.safetensors       the last epoch's model; optimizer.safetensors its Adam state (tensors; the param
                         groups in the metadata); state.json the epoch, best figures, history, settings
  history.jsonl          one JSON object per epoch

Every file is written atomically (`atomic`), state.json after the checkpoints, so an interrupted save leaves
files of different epochs, which `load_checkpoint` refuses instead of resuming from a mix.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from .atomic import atomic_write_bytes
from .models import ModelError, load_model, save_model
from .train_config import TrainError

__all__ = ["STATE_VERSION", "read_state", "load_checkpoint", "save_checkpoint", "save_optimizer", "load_optimizer"]

STATE_VERSION = 1


def read_state(out, resume: bool) -> dict | None:
    """The state.json of the run in ``out`` when resuming it, None when there is none to resume; raises
    `TrainError` where ``out`` holds a run and ``resume`` is false, or its state cannot be read."""
    out = Path(out)
    state_path = out / "state.json"
    if not state_path.exists():
        return None
    if not resume:
        raise TrainError(f"{out}: already holds a training run (state.json); pass --resume to continue it "
                         "or choose another --out")
    try:
        state = json.loads(state_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise TrainError(f"{state_path}: cannot read ({exc})") from None
    if state.get("version") != STATE_VERSION:
        raise TrainError(f"{state_path}: state version {state.get('version')!r}, expected {STATE_VERSION}")
    return state


def load_checkpoint(out, state: dict, net: torch.nn.Module, optimizer: torch.optim.Optimizer) -> None:
    """Restore the last epoch's weights into ``net`` and the optimizer's state, after checking that both
    files are of the epoch ``state`` records."""
    out = Path(out)
    try:
        loaded = load_model(out / "last.safetensors")
    except ModelError as exc:
        raise TrainError(f"cannot resume: {exc}") from None
    opt_epoch = load_optimizer(out / "optimizer.safetensors", optimizer)
    model_epoch = loaded.metadata.get("training", {}).get("epoch")
    if not (opt_epoch == model_epoch == state["epoch"]):
        raise TrainError(f"{out}: checkpoint files are of different epochs (state {state['epoch']}, model "
                         f"{model_epoch}, optimizer {opt_epoch}): the save was interrupted; start again")
    net.load_state_dict(loaded.net.state_dict())


def save_checkpoint(out, net: torch.nn.Module, optimizer: torch.optim.Optimizer, metadata: dict, state: dict,
                    best: bool, half: bool = False) -> None:
    """Write the epoch ``state["epoch"]``: optimizer, last.safetensors, model.safetensors where ``best``
    (in float16 where ``half``), then state.json and history.jsonl (``state["history"]``)."""
    out = Path(out)
    save_optimizer(out / "optimizer.safetensors", optimizer, state["epoch"])
    save_model(out / "last.safetensors", net, metadata)
    if best:
        save_model(out / "model.safetensors", net, metadata, half=half)
    atomic_write_bytes(out / "state.json", (json.dumps(state, indent=1) + "\n").encode())
    atomic_write_bytes(out / "history.jsonl", "".join(json.dumps(r) + "\n" for r in state["history"]).encode())


def save_optimizer(path, optimizer: torch.optim.Optimizer, epoch: int) -> None:
    """Adam's state as safetensors: tensors "state.<param>.<name>", param groups in the metadata."""
    from safetensors.torch import save

    sd = optimizer.state_dict()
    tensors = {}
    for idx, st in sd["state"].items():
        for name, value in st.items():
            tensors[f"state.{idx}.{name}"] = torch.as_tensor(value).detach().cpu().contiguous()
    meta = {"param_groups": json.dumps(sd["param_groups"]), "epoch": str(epoch)}
    atomic_write_bytes(path, save(tensors, metadata=meta))


def load_optimizer(path, optimizer: torch.optim.Optimizer) -> int:
    """Restore Adam's state saved by `save_optimizer`; returns the epoch it was saved at."""
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load

    try:
        with safe_open(str(path), "pt") as f:
            meta = f.metadata() or {}
        tensors = load(Path(path).read_bytes())
        groups = json.loads(meta["param_groups"])
        epoch = int(meta["epoch"])
    except (SafetensorError, OSError, KeyError, ValueError) as exc:
        raise TrainError(f"{path}: cannot read the optimizer state ({exc})") from None
    state: dict = {}
    for key, value in tensors.items():
        _, idx, name = key.split(".", 2)
        state.setdefault(int(idx), {})[name] = value
    try:
        optimizer.load_state_dict({"state": state, "param_groups": groups})
    except (ValueError, KeyError, RuntimeError) as exc:
        raise TrainError(f"{path}: optimizer state does not fit the model ({exc})") from None
    return epoch
