"""The step loop of training and what fine-tuning shares with it: the loss, one pass of optimizer steps
(training's; fine-tuning runs its heads on a cached trunk, `finetune`), evaluation, seeding and progress
reports.

Loss: cross-entropy over the real, labelled faces of the work mesh, weighted by face area (the metric is
area-weighted accuracy) unless ``area_weighted`` is false; the logits are restricted to the shape's category
(its head's, where the network has one). One mesh per step: each has its own h.

`run_steps` is the one loop: for each (sample, variant) it zeroes the gradients, runs the loss forward and
backward and takes an optimizer step. Under `distributed.Dist` the network is a
`torch.nn.parallel.DistributedDataParallel`, whose backward averages the gradients over the processes, so the
loop is the same on one process or several.
"""
from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterable

import numpy as np
import torch

from .train_data import Sample

__all__ = ["masked_loss", "step_loss", "run_steps", "evaluate_samples", "category_means", "seed_torch",
           "Progress"]


def masked_loss(logits: torch.Tensor, targets: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted cross-entropy over the nodes with a target: logits (h, k), targets (h,) long with -1 for
    fake and unlabelled nodes (they add nothing, not even to the normaliser), weights (h,)."""
    if logits.dim() != 2 or targets.shape != logits.shape[:1] or weights.shape != logits.shape[:1]:
        raise ValueError(f"logits (h, k), targets (h,), weights (h,) expected, got {tuple(logits.shape)}, "
                         f"{tuple(targets.shape)}, {tuple(weights.shape)}")
    mask = targets >= 0
    per_face = torch.nn.functional.cross_entropy(logits[mask], targets[mask], reduction="none")
    w = weights[mask]
    return (per_face * w).sum() / w.sum().clamp(min=1e-12)


def step_loss(net, sample: Sample, k: int, area_weighted: bool, device):
    """(loss, correct area, labelled area) for one mesh with variant k; logits restricted to its category
    (from its category's head, where the network has one)."""
    x, neighbours, real, targets, weights, areas = sample.tensors(k, area_weighted, device)
    logits = net(x, neighbours, real, sample.category)[0].index_select(1, sample.label_ids)  # (h, k)
    return scored_loss(logits, targets, weights, areas)


def scored_loss(logits: torch.Tensor, targets: torch.Tensor, weights: torch.Tensor, areas: torch.Tensor):
    """(`masked_loss`, correct area, labelled area) of logits (h, k) restricted to a shape's category, with
    `Sample.tensors`' targets, weights and areas (h,)."""
    loss = masked_loss(logits, targets, weights)
    mask = targets >= 0
    with torch.no_grad():
        area = areas[mask]
        correct = (logits[mask].argmax(1) == targets[mask]).to(area.dtype)
        return loss, float((correct * area).sum()), float(area.sum())


def run_steps(net, optimizer: torch.optim.Optimizer, steps: Iterable[tuple[Sample, int]], area_weighted: bool,
              device, on_step: Callable[[float, float, float], None] | None = None) -> tuple[float, float, float]:
    """One optimizer step per (sample, variant k) of ``steps``, in order; ``on_step(loss, correct area,
    labelled area)`` after each. Returns the sums of the three over the steps."""
    loss_sum, correct_sum, area_sum = 0.0, 0.0, 0.0
    for sample, k in steps:
        optimizer.zero_grad(set_to_none=True)
        loss, correct, area = step_loss(net, sample, k, area_weighted, device)
        loss.backward()
        optimizer.step()
        value = float(loss.detach())
        loss_sum, correct_sum, area_sum = loss_sum + value, correct_sum + correct, area_sum + area
        if on_step is not None:
            on_step(value, correct, area)
    return loss_sum, correct_sum, area_sum


def evaluate_samples(net, samples: list[Sample], device) -> list[float]:
    """Area-weighted accuracy on the work mesh of each sample (variant 0, eval mode)."""
    was = net.training
    net.eval()
    out = []
    with torch.no_grad():
        for s in samples:
            _, correct, area = step_loss(net, s, 0, True, device)
            out.append(correct / area if area > 0 else float("nan"))
    net.train(was)
    return out


def category_means(names_categories: list[str], accuracies: list[float]) -> tuple[float | None, dict]:
    """Mean over categories of the per-category mean accuracy, and the per-category means."""
    per: dict[str, list[float]] = {}
    for cat, acc in zip(names_categories, accuracies):
        if not math.isnan(acc):
            per.setdefault(cat, []).append(acc)
    means = {c: float(np.mean(v)) for c, v in sorted(per.items())}
    return (float(np.mean(list(means.values()))) if means else None), means


def seed_torch(*parts: int) -> None:
    """Seed torch (dropout) from ``parts`` (run seed, epoch, rank, ...) through numpy's SeedSequence, so every
    epoch's draws depend on its parts alone and --resume continues exactly."""
    torch.manual_seed(int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0] >> 1))


class Progress:
    """Prints JSON lines to stdout (--progress jsonl), draws a tqdm bar on stderr (bar), or stays quiet."""

    def __init__(self, mode: str, enabled: bool):
        self.mode = mode if enabled else "none"
        self.bar = None
        self.t0 = time.perf_counter()

    def seconds(self) -> float:
        return round(time.perf_counter() - self.t0, 3)

    def emit(self, event: str, **fields) -> None:
        if self.mode == "jsonl":
            obj = {"event": event, **fields, "seconds": fields.get("seconds", self.seconds())}
            sys.stdout.write(json.dumps(obj) + "\n")
            sys.stdout.flush()

    def start_epoch(self, epoch: int, total: int) -> None:
        if self.mode == "bar":
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=f"epoch {epoch}", file=sys.stderr, leave=True, dynamic_ncols=True)

    def step(self, **fields) -> None:
        self.emit("step", **fields)
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{fields['loss']:.3f}", acc=f"{fields['train_accuracy']:.3f}")

    def end_epoch(self, **fields) -> None:
        if self.bar is not None:
            val = fields.get("val_accuracy")
            self.bar.set_postfix(loss=f"{fields['loss']:.3f}", acc=f"{fields['train_accuracy']:.3f}",
                                 val="-" if val is None else f"{val:.3f}")
            self.bar.close()
            self.bar = None
        self.emit("epoch", **fields)

    def message(self, text: str) -> None:
        if self.mode == "bar":
            print(text, file=sys.stderr, flush=True)
