"""Per-category heads for a joint model (`sfcn finetune`).

A joint model over many categories shares every layer; only the restriction of the logits to a category's
labels is its own. Fine-tuning gives each category its own copy of the last `model.HEAD_STAGES` transposed
convolutions and of the output layer (`model.CategoryHead`), trained on that category's shapes alone while
the rest of the network stays frozen. The heads are small (about 50k weights a category at width 0.75), so a
model with 19 of them grows by a few megabytes, and inference runs the category's head where the shared
layers ran before (`SFCN.forward(..., category=c)`).

The shapes are the ones the model was trained on (its metadata's ``training.train_shapes`` and
``val_shapes``, found in ``dataset``, by default the dataset it was trained on), prepared as it was
(`prepare.prepare_mesh`, cached; its augmentation variants); the held-out ``test_shapes`` of a fold model are
evaluated each epoch for the record only and choose nothing. A category the model has no training shapes
of (a fold that holds all of them out) gets no head. Each head starts as a copy of the shared
layers, then takes ``epochs`` passes over its category's shapes in a seeded order, Adam at ``lr``, with the
cross-entropy of `train_loop.step_loss` the member was trained with (its ``training.loss``: area-weighted,
or ``uniform``, every face alike; ``loss`` overrides it) (dropout on, as in training), in the step loop
training uses (`train_loop.run_steps`). The last epoch's heads are kept. An ensemble is fine-tuned member
by member, each on its own shapes.

The output file is the input model with heads added (a new file, its weights stored in the input's
precision; the input is never written) and
``finetune`` in its metadata (settings, command, per category the training and held-out accuracy of the
last epoch before and after).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import datasets
from .errors import SFCNError
from .model import SFCN, SFCNEnsemble
from .models import ModelError, load_model, save_model
from .train_config import TrainConfig, TrainError
from .train_data import prepare_samples
from .train_loop import Progress, evaluate_samples, run_steps, seed_torch


class FinetuneError(SFCNError, ValueError):
    """Fine-tuning cannot run (a bad model, shapes missing from the dataset, an unknown category); the
    message names the file or folder and the problem."""


@dataclass
class FinetuneConfig:
    model: str
    out: str
    dataset: str | None = None  # None: the dataset named in the model's training metadata
    categories: list[str] | None = None  # None: every category of the model
    epochs: int = 10
    lr: float = 1e-3
    seed: int = 0
    loss: str | None = None  # "area" or "uniform"; None: each member's own training loss (else "area")
    threads: int | None = None
    progress: str = "bar"
    command: str = ""

    def check(self) -> None:
        if self.epochs < 1:
            raise FinetuneError(f"epochs must be >= 1, got {self.epochs}")
        if not self.lr > 0:
            raise FinetuneError(f"lr must be positive, got {self.lr}")
        if self.loss not in (None, "area", "uniform"):
            raise FinetuneError(f"loss must be 'area' or 'uniform', got {self.loss!r}")
        if Path(self.out).resolve() == Path(self.model).resolve():
            raise FinetuneError(f"{self.out}: the output must be another file than the model it starts from")


def member_shapes(training: dict, dataset: str, where: str) -> tuple[list, list]:
    """(train + validation shapes, test shapes) a member was trained and held out on, found in ``dataset``."""
    try:
        found = {str(Path(s.mesh_path).resolve()): s for s in datasets.discover(dataset)}
    except datasets.DatasetError as exc:
        raise FinetuneError(str(exc)) from None

    def resolve(key: str) -> list:
        out = []
        for rel in training.get(key) or []:
            path = str((Path(dataset) / rel).resolve())
            if path not in found:
                raise FinetuneError(f"{where}: its {key} lists {rel}, which is not a labelled shape of {dataset}")
            out.append(found[path])
        return out

    trained = resolve("train_shapes") + resolve("val_shapes")
    if not trained:
        raise FinetuneError(f"{where}: its metadata lists no training shapes (training.train_shapes)")
    return trained, resolve("test_shapes")


def _prep_config(training: dict, dataset: str) -> TrainConfig:
    """The preparation the member was trained with, as a TrainConfig (only its preparation settings are used)."""
    config = TrainConfig(dataset=dataset, out="", work_faces=training.get("work_faces"),
                         augment=int(training.get("augment", 1)), levels=int(training.get("levels", 10)),
                         n_neighbours=int(training.get("n_neighbours", 8)),
                         extra_features=list(training.get("extra_features") or []))
    try:
        config.check()
    except TrainError as exc:
        raise FinetuneError(str(exc)) from None
    return config


def _finetune_member(net: SFCN, training: dict, config: FinetuneConfig, label_names: list[str],
                     categories: dict, member: int, progress: Progress, where: str) -> tuple[SFCN, dict]:
    dataset = config.dataset or training.get("dataset")
    if not dataset:
        raise FinetuneError(f"{where}: its metadata names no dataset; pass --dataset")
    trained, held_out = member_shapes(training, dataset, where)
    prep = _prep_config(training, dataset)
    loss = config.loss or training.get("loss") or "area"
    if loss not in ("area", "uniform"):
        raise FinetuneError(f"{where}: its training.loss is {loss!r}, expected 'area' or 'uniform'; pass --loss")
    # a category all of whose shapes a fold holds out keeps the shared layers
    wanted = config.categories or sorted(c for c in categories if any(s.category == c for s in trained))
    tuned = net.with_heads(wanted)
    for p in tuned.parameters():
        p.requires_grad_(False)
    bar = None
    if progress.mode == "bar":
        from tqdm import tqdm

        bar = tqdm(total=len(wanted) * config.epochs, desc=f"member {member}", unit="epoch", dynamic_ncols=True)
    report = {}
    for ci, category in enumerate(wanted):
        train_shapes = [s for s in trained if s.category == category]
        if not train_shapes:
            raise FinetuneError(f"{where}: no training shapes of category {category} in {dataset}")
        train_samples = prepare_samples(train_shapes, prep, categories, label_names, "cpu")
        test_samples = prepare_samples([s for s in held_out if s.category == category], prep, categories,
                                       label_names, "cpu", n_variants=1)
        head = tuned.head(category)
        before = {"train": float(np.mean(evaluate_samples(tuned, train_samples, "cpu"))),
                  "test": float(np.mean(evaluate_samples(tuned, test_samples, "cpu"))) if test_samples else None}
        params = list(head.parameters())
        for p in params:
            p.requires_grad_(True)
        optimizer = torch.optim.Adam(params, lr=config.lr, betas=(0.9, 0.999))
        tuned.train()
        for epoch in range(config.epochs):
            rng = np.random.default_rng([config.seed, member, ci, epoch])
            seed_torch(config.seed, member, ci, epoch)
            order = rng.permutation(len(train_samples))  # then one variant per step, drawn in step order
            steps = [(train_samples[i], int(rng.integers(len(train_samples[i].variants)))) for i in order]
            loss_sum, correct_sum, area_sum = run_steps(tuned, optimizer, steps, loss == "area", "cpu")
            test = float(np.mean(evaluate_samples(tuned, test_samples, "cpu"))) if test_samples else None
            tuned.train()
            train_acc = correct_sum / area_sum if area_sum > 0 else None
            progress.emit("epoch", member=member, category=category, epoch=epoch + 1,
                          loss=loss_sum / len(train_samples), train_accuracy=train_acc, test_accuracy=test)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(category=category, acc="-" if train_acc is None else f"{train_acc:.3f}")
        for p in params:
            p.requires_grad_(False)
        after = {"train": float(np.mean(evaluate_samples(tuned, train_samples, "cpu"))),
                 "test": float(np.mean(evaluate_samples(tuned, test_samples, "cpu"))) if test_samples else None}
        report[category] = {"shapes": len(train_samples), "held_out": len(test_samples), "loss": loss,
                            "before": before, "after": after}
    if bar is not None:
        bar.close()
    tuned.eval()
    return tuned, report


def finetune(config: FinetuneConfig) -> dict:
    """Add per-category heads to ``config.model`` and write the result to ``config.out``; returns the
    report stored under ``finetune`` in the new file's metadata."""
    config.check()
    if config.threads:
        torch.set_num_threads(int(config.threads))
    progress = Progress(config.progress, True)
    started = time.perf_counter()
    try:
        loaded = load_model(config.model)
    except ModelError as exc:
        raise FinetuneError(str(exc)) from None
    meta = loaded.metadata
    if config.categories:
        unknown = [c for c in config.categories if c not in loaded.categories]
        if unknown:
            raise FinetuneError(f"{config.model}: no category {', '.join(unknown)} in the model "
                                f"(it has {', '.join(sorted(loaded.categories))})")
    ensemble = isinstance(loaded.net, SFCNEnsemble)
    members = list(loaded.net.members) if ensemble else [loaded.net]
    trainings = [m.get("training") or {} for m in meta["ensemble"]] if ensemble else [meta.get("training") or {}]
    tuned, reports = [], []
    for k, (net, training) in enumerate(zip(members, trainings)):
        net_k, report = _finetune_member(net, training, config, loaded.label_names, loaded.categories, k,
                                         progress, config.model)
        tuned.append(net_k)
        reports.append(report)
    result = tuned[0] if not ensemble else SFCNEnsemble(tuned)
    summary = {}
    for phase in ("before", "after"):
        for split in ("train", "test"):
            per = {c: float(np.mean([r[c][phase][split] for r in reports])) for c in reports[0]
                   if all(r[c][phase][split] is not None for r in reports)}
            summary[f"{split}_{phase}"] = float(np.mean(list(per.values()))) if per else None
    report = {"epochs": config.epochs, "lr": config.lr, "seed": config.seed, "loss": config.loss,
              "command": config.command,
              "dataset": config.dataset, "from": Path(config.model).name, "members": reports,
              "summary": summary, "seconds": round(time.perf_counter() - started, 1),
              "metric": "area-weighted face accuracy on the work mesh, mean over shapes; the member's "
                        "heads before and after fine-tuning"}
    out_meta = {**meta, "finetune": report}
    save_model(config.out, result, out_meta, half=meta.get("weights_dtype") == "float16")
    progress.emit("done", model=str(config.out), **summary)
    return report
