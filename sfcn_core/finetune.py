"""Per-category heads for a joint model (`sfcn finetune`).

A joint model over many categories shares every layer; only the restriction of the logits to a category's
labels is its own. Fine-tuning gives each category its own copy of the last `model.HEAD_STAGES` transposed
convolutions and of the output layer (`model.CategoryHead`), trained on that category's shapes alone while
the rest of the network stays frozen. The heads are small (about 50k weights a category at width 0.75), so a
model with 19 of them grows by a few megabytes, and inference runs the category's head where the shared
layers ran before (`SFCN.forward(..., category=c)`).

The shapes are the ones the model was trained on (its metadata's ``training.train_shapes`` and ``val_shapes``,
found in ``dataset``, by default the dataset it was trained on), prepared as it was (`prepare.prepare_mesh`,
cached; its augmentation variants); the held-out ``test_shapes`` of a fold model are evaluated each epoch for
the record only and choose nothing. ``add_shapes`` folders add more labelled shapes of the fine-tuned
categories (a folder's category is its name, as in `datasets.discover`) to every member's training shapes, for
heads that should hold on shapes from other sources than the model's dataset; each added shape's label names
must be names the model has for its category. A category the model has no training shapes of (a fold that
holds all of them out) gets no head. Each head starts as a copy of the shared layers (or, where the model has
one, as that head), then takes ``epochs`` passes over its category's shapes in a seeded order, Adam at ``lr``,
with the cross-entropy of `train_loop.scored_loss` the member was trained with (its ``training.loss``:
area-weighted, or ``uniform``, every face alike; ``loss`` overrides it). Everything below the heads is frozen and the
same for every category, so it runs once per shape variant (`SFCN.trunk`, eval mode: the heads learn from what
inference gives them) and each step runs the head alone (`SFCN.head_logits`). The last epoch's heads are kept.
An ensemble is fine-tuned member by member, each on its own shapes.

On a folder of labelled shapes (``shapes``: what the viewer's "Add to dataset" writes, any layout
`datasets.discover` reads) the heads are trained on that folder's shapes instead. A category the model has
gets its head trained in its own label space (a label the model's category does not have is an error that
names the file); a category it does not have (matched case-insensitively, `category.find_category`) is a
new category: its labels (the folder's, `train_data.label_space`) join the model's label space and it gets
a head with an output layer of their number, starting at zero (`SFCN.with_heads`); the shared layers and
every other head stay exactly what they were, so the other categories segment as before. The new shapes'
descriptors join the ``category_index`` (the automatic category knows the new one) and their label pairs
the ``label_adjacency``.

The output file is the input model with heads added (a new file, its weights stored in the input's
precision; the input is never written) and
``finetune`` in its metadata (settings, command, per category the training and held-out accuracy of the
last epoch before and after).
"""
from __future__ import annotations

import dataclasses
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
from .train_data import label_space, prepare_samples
from .train_loop import Progress, evaluate_samples, scored_loss, seed_torch


class FinetuneError(SFCNError, ValueError):
    """Fine-tuning cannot run (a bad model, shapes missing from the dataset, an unknown category); the
    message names the file or folder and the problem."""


@dataclass
class FinetuneConfig:
    model: str
    out: str
    dataset: str | None = None  # None: the dataset named in the model's training metadata
    shapes: str | None = None  # a folder of labelled shapes to train on instead of the model's own (new categories)
    categories: list[str] | None = None  # None: every category of the model
    add_shapes: list[str] | None = None  # more labelled folders whose shapes join each member's training shapes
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
        if self.shapes is not None and self.dataset is not None:
            raise FinetuneError("give the shapes to train on (a folder) or the dataset of the model's own "
                                "training shapes, not both")


def member_shapes(training: dict, dataset: str, where: str) -> tuple[list, list]:
    """(train + validation shapes, test shapes) a member was trained and held out on, found in ``dataset``."""
    try:
        found = {str(Path(s.mesh_path).resolve()): s for s in datasets.discover(dataset)}
    except datasets.DatasetError as exc:
        raise FinetuneError(str(exc)) from None

    def resolve(key: str) -> list:
        out = []
        for rel in training.get(key) or []:
            path = str((Path(dataset) / datasets.listed_name(rel)).resolve())
            if path not in found:
                raise FinetuneError(f"{where}: its {key} lists {rel}, which is not a labelled shape of {dataset}")
            out.append(found[path])
        return out

    trained = resolve("train_shapes") + resolve("val_shapes")
    if not trained:
        raise FinetuneError(f"{where}: its metadata lists no training shapes (training.train_shapes)")
    return trained, resolve("test_shapes")


def added_shapes(folders, loaded, wanted) -> list:
    """The labelled shapes below ``folders`` whose category is one of ``loaded``'s (a `LoadedModel`) and of
    ``wanted`` (None: any), each spelled as the model spells it and checked to carry only label names the
    model has for its category (`_as_model_category`); raises `FinetuneError` naming the file and the unknown
    names otherwise, or naming a folder with no such shape."""
    from .category import find_category

    out = []
    for folder in folders or []:
        try:
            found = datasets.discover(folder)
        except datasets.DatasetError as exc:
            raise FinetuneError(str(exc)) from None
        # only the shapes of the categories being fine-tuned are checked (and used)
        found = [s for s in found if (known := find_category(loaded, s.category)) is not None
                 and (wanted is None or known in wanted)]
        if not found:
            raise FinetuneError(f"{folder}: no labelled shape of the categories being fine-tuned "
                                f"({', '.join(sorted(wanted or loaded.categories))})")
        out.extend(_as_model_category(s, loaded) for s in found)
    return out


def _as_model_category(shape, loaded):
    """``shape`` (a `datasets` shape) with its category spelled as ``loaded`` spells it (matched
    case-insensitively, `category.find_category`), or None where the model has no such category; raises
    `FinetuneError` naming the label file where a label is not one of that category's."""
    from .category import find_category
    from .labels import strip_category

    known = find_category(loaded, shape.category)
    if known is None:
        return None
    names = [strip_category(n, known) for n in loaded.label_names if n.startswith(f"{known}/")]
    unknown = [n for n in (strip_category(n, known) for n in shape.label_names) if n not in names]
    if unknown:
        raise FinetuneError(f"{shape.label_path}: label {', '.join(unknown[:5])} is not a label of the "
                            f"model's category {known} (it has {', '.join(names)}); relabel the shape, or "
                            "put it under a new category name to give that category labels of its own")
    return dataclasses.replace(shape, category=known)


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


def _accuracy(net, samples) -> float | None:
    return float(np.mean(evaluate_samples(net, samples, "cpu"))) if samples else None


def _train_head(tuned: SFCN, category: str, train_samples: list, test_samples: list, config: FinetuneConfig,
                seed: tuple[int, int], progress: Progress, bar, area_weighted: bool) -> dict:
    """Train ``category``'s head of ``tuned`` (every parameter frozen on entry and on return) on the
    samples; ``seed``: (member, category number), with ``config.seed`` and the epoch, seeds the shape
    order and dropout. Returns the category's report entry."""
    member = seed[0]
    head = tuned.head(category)
    before = {"train": _accuracy(tuned, train_samples), "test": _accuracy(tuned, test_samples)}
    params = list(head.parameters())
    for p in params:
        p.requires_grad_(True)
    optimizer = torch.optim.Adam(params, lr=config.lr, betas=(0.9, 0.999))
    tuned.eval()  # the trunk as inference runs it; the head has no dropout
    trunks: dict[tuple[int, int], tuple] = {}  # (sample, variant) -> `SFCN.trunk`'s output
    for epoch in range(config.epochs):
        rng = np.random.default_rng([config.seed, *seed, epoch])
        seed_torch(config.seed, *seed, epoch)
        order = rng.permutation(len(train_samples))  # then one variant per step, drawn in step order
        loss_sum, correct_sum, area_sum = 0.0, 0.0, 0.0
        for i in order:
            k = int(rng.integers(len(train_samples[i].variants)))
            x, neighbours, real, targets, weights, areas = train_samples[i].tensors(k, area_weighted, "cpu")
            if (i, k) not in trunks:
                with torch.no_grad():
                    trunks[i, k] = tuned.trunk(x, neighbours, real)
            optimizer.zero_grad(set_to_none=True)
            logits = tuned.head_logits(*trunks[i, k], category)[0].index_select(1, train_samples[i].label_ids)
            loss, correct, area = scored_loss(logits, targets, weights, areas)
            loss.backward()
            optimizer.step()
            loss_sum, correct_sum, area_sum = loss_sum + float(loss.detach()), correct_sum + correct, area_sum + area
        test = _accuracy(tuned, test_samples)
        train_acc = correct_sum / area_sum if area_sum > 0 else None
        progress.emit("epoch", member=member, category=category, epoch=epoch + 1,
                      loss=loss_sum / len(train_samples), train_accuracy=train_acc, test_accuracy=test)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(category=category, acc="-" if train_acc is None else f"{train_acc:.3f}")
    for p in params:
        p.requires_grad_(False)
    tuned.eval()
    # the last epoch's test figure is the heads' as they are kept
    return {"shapes": len(train_samples), "held_out": len(test_samples), "before": before,
            "after": {"train": _accuracy(tuned, train_samples), "test": test}}


def _member_loss(config: FinetuneConfig, training: dict, where: str) -> str:
    """The heads' loss: ``config.loss``, else the one the member was trained with, else "area"."""
    loss = config.loss or training.get("loss") or "area"
    if loss not in ("area", "uniform"):
        raise FinetuneError(f"{where}: its training.loss is {loss!r}, expected 'area' or 'uniform'; pass --loss")
    return loss


def _finetune_member(net: SFCN, training: dict, config: FinetuneConfig, label_names: list[str],
                     categories: dict, member: int, progress: Progress, where: str,
                     extra: list) -> tuple[SFCN, dict]:
    dataset = config.dataset or training.get("dataset")
    if not dataset:
        raise FinetuneError(f"{where}: its metadata names no dataset; pass --dataset")
    trained, held_out = member_shapes(training, dataset, where)
    trained = trained + extra
    prep = _prep_config(training, dataset)
    loss = _member_loss(config, training, where)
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
        report[category] = _train_head(tuned, category, train_samples, test_samples, config, (member, ci),
                                       progress, bar, loss == "area")
        report[category]["added"] = sum(s.category == category for s in extra)
        report[category]["loss"] = loss
    if bar is not None:
        bar.close()
    tuned.eval()
    return tuned, report


@dataclass
class FolderPlan:
    """What a folder of labelled shapes adds to a model: its shapes (their categories spelled as the model
    spells them), and the model's label space with the folder's new categories appended: label_names [L],
    label_colours [L], categories {category: [label ids]}, new {category: [label ids]} (those not in the model)."""

    shapes: list
    label_names: list[str]
    label_colours: list
    categories: dict[str, list[int]]
    new: dict[str, list[int]]


def folder_plan(folder: str, loaded, only: list[str] | None = None) -> FolderPlan:
    """The `FolderPlan` of fine-tuning ``loaded`` (a `LoadedModel`) on the labelled shapes below ``folder``
    (those of the categories ``only``, where given). Raises `FinetuneError` naming the folder or the label
    file: no labelled shapes, a category not in the folder, a shape of one of the model's categories with a
    label that category does not have, a new category of fewer than two labels."""
    from .labels import strip_category

    try:
        found = datasets.discover(folder)
    except datasets.DatasetError as exc:
        raise FinetuneError(str(exc)) from None
    if only:
        have = {s.category for s in found}
        missing = [c for c in only if c not in have]
        if missing:
            raise FinetuneError(f"{folder}: no shapes of category {', '.join(missing)} "
                                f"(it has {', '.join(sorted(have))})")
        found = [s for s in found if s.category in only]
    shapes, new_shapes = [], []
    for shape in found:
        known = _as_model_category(shape, loaded)
        if known is None:
            new_shapes.append(shape)
        else:
            shapes.append(known)
    label_names, colours = list(loaded.label_names), [list(c) for c in loaded.metadata["label_colours"]]
    categories, new = {c: list(ids) for c, ids in loaded.categories.items()}, {}
    if new_shapes:
        names, cats, cols = label_space(new_shapes)
        for cat, ids in cats.items():
            if len(ids) < 2:
                where = next(s.label_path for s in new_shapes if s.category == cat)
                raise FinetuneError(f"{where}: the new category {cat} has only the label "
                                    f"{strip_category(names[ids[0]])}; a category needs two or more labels")
            new[cat] = categories[cat] = [len(label_names) + i for i in ids]
        label_names += names
        colours += cols
        shapes += new_shapes
    return FolderPlan(shapes, label_names, colours, categories, new)


def _finetune_member_on_folder(net: SFCN, training: dict, config: FinetuneConfig, plan: FolderPlan, samples: dict,
                               member: int, progress: Progress) -> tuple[SFCN, dict]:
    """One member's heads for the folder's categories, trained on its shapes; ``samples`` caches the
    prepared shapes by preparation, for the next member."""
    prep = _prep_config(training, config.shapes)
    key = (prep.work_faces, prep.augment, prep.levels, prep.n_neighbours, tuple(prep.extra_features))
    if key not in samples:
        samples[key] = prepare_samples(plan.shapes, prep, plan.categories, plan.label_names, "cpu")
    prepared = samples[key]
    wanted = sorted({s.category for s in prepared})
    tuned = net.with_heads(wanted, {c: plan.new[c] for c in wanted if c in plan.new})
    for p in tuned.parameters():
        p.requires_grad_(False)
    bar = None
    if progress.mode == "bar":
        from tqdm import tqdm

        bar = tqdm(total=len(wanted) * config.epochs, desc=f"member {member}", unit="epoch", dynamic_ncols=True)
    loss = _member_loss(config, training, config.model)
    report = {category: _train_head(tuned, category, [s for s in prepared if s.category == category], [], config,
                                    (member, ci), progress, bar, loss == "area") | {"loss": loss}
              for ci, category in enumerate(wanted)}
    if bar is not None:
        bar.close()
    return tuned, report


def _folder_metadata(meta: dict, plan: FolderPlan, samples: list) -> dict:
    """The model's metadata with the folder's new categories: label space, category index (the new
    shapes' descriptors, variant 0) and label adjacency."""
    from .category import build_index, shape_descriptor

    meta = {**meta, "label_names": plan.label_names, "label_colours": plan.label_colours,
            "categories": plan.categories}
    if "label_adjacency" in meta:
        met = {tuple(p) for p in meta["label_adjacency"]}.union(*[s.adjacent for s in samples])
        meta["label_adjacency"] = [list(p) for p in sorted(met)]
    index = meta.get("category_index")
    if index is not None and plan.new:
        added = [s for s in samples if s.category in plan.new]
        descriptors = list(index["descriptors"]) + [
            shape_descriptor(s.variants[0].features.numpy(), s.variants[0].areas).tolist() for s in added]
        meta["category_index"] = build_index(descriptors, list(index["categories"]) + [s.category for s in added],
                                             index.get("others", ()), bool(index.get("subdivided")) and all(
                                                 s.variants[0].subdivided for s in added))
    return meta


def _folder_banks(plan: FolderPlan, samples: list, banked: set) -> dict:
    """{category: `label_bank.build` of its shapes' network inputs and labels (variant 0, the preparation
    `pipeline.segment` makes)} for the folder's new categories and those that have a bank already (the
    head was trained on this folder's shapes again, so the bank is made from them too)."""
    from . import label_bank

    banks = {}
    for category in sorted({s.category for s in samples} & (set(plan.new) | banked)):
        mine = [s for s in samples if s.category == category]
        labels = [np.where(s.variants[0].targets >= 0, s.label_ids.numpy()[np.maximum(s.variants[0].targets, 0)], -1)
                  for s in mine]
        banks[category] = label_bank.build([s.variants[0].features.numpy() for s in mine], labels)
    return banks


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
    if config.shapes is not None and config.add_shapes:
        raise FinetuneError("--add-shapes joins the model's own training shapes; with --shapes the folder's "
                            "shapes are the training shapes: give one of the two")
    plan = folder_plan(config.shapes, loaded, config.categories) if config.shapes is not None else None
    if config.categories and plan is None:
        unknown = [c for c in config.categories if c not in loaded.categories]
        if unknown:
            raise FinetuneError(f"{config.model}: no category {', '.join(unknown)} in the model "
                                f"(it has {', '.join(sorted(loaded.categories))})")
    ensemble = isinstance(loaded.net, SFCNEnsemble)
    members = list(loaded.net.members) if ensemble else [loaded.net]
    trainings = [m.get("training") or {} for m in meta["ensemble"]] if ensemble else [meta.get("training") or {}]
    extra = added_shapes(config.add_shapes, loaded, config.categories)
    tuned, reports, samples = [], [], {}
    for k, (net, training) in enumerate(zip(members, trainings)):
        if plan is None:
            net_k, report = _finetune_member(net, training, config, loaded.label_names, loaded.categories, k,
                                             progress, config.model, extra)
        else:
            net_k, report = _finetune_member_on_folder(net, training, config, plan, samples, k, progress)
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
              "dataset": config.dataset, "add_shapes": [str(f) for f in config.add_shapes or []],
              "from": Path(config.model).name, "members": reports,
              **({"shapes": config.shapes, "shape_files": [datasets.relative_name(s.mesh_path, config.shapes)
                                                          for s in plan.shapes],
                  "new_categories": {c: [plan.label_names[i] for i in ids] for c, ids in plan.new.items()}}
                 if plan is not None else {}),
              "summary": summary, "seconds": round(time.perf_counter() - started, 1),
              "metric": "area-weighted face accuracy on the work mesh, mean over shapes; the member's "
                        "heads before and after fine-tuning"}
    banks = dict(loaded.banks)
    if plan is not None:
        meta = _folder_metadata(meta, plan, next(iter(samples.values())))
        banks.update(_folder_banks(plan, next(iter(samples.values())), set(loaded.banks)))
    out_meta = {**meta, "finetune": report}
    save_model(config.out, result, out_meta, half=meta.get("weights_dtype") == "float16", banks=banks)
    progress.emit("done", model=str(config.out), **summary)
    return report
