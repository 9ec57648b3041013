"""What a training run trains on: the shapes, the label space and the prepared samples.

Shapes: `datasets.discover` finds them; ``categories`` keeps some; ``max_shapes`` takes a few round-robin over
the categories; ``--folds K --fold I`` holds out fold I of `datasets.kfold` (stratified by category) as the
test part. From the remaining shapes a validation subset is taken per category (``val_fraction``, at least one
shape where a category has 2 or more); it chooses the best checkpoint. The held-out fold is evaluated for the
record only: it never chooses anything.

Every shape is prepared once through `prepare.prepare_mesh` (work mesh, features, pyramid: all cached).
Augmentation (``augment`` > 1): variant k of a shape is prepared at another working resolution
(`prepare.variant_settings`: +10%, -10%, +20%, ...) with pyramid seed k, i.e. another triangulation,
another coarsening and other neighbourhoods; each epoch a training shape uses one of its variants, validation
always variant 0 (the model's own settings). Pyramid seeds alone change nothing measurable: on PSB the
seeded coarsening only breaks exact ties, and Human/1's pyramids for seeds 0 and 1 were identical. Labels
go to the work mesh through `prepare.work_labels`.

Label space: label ``i`` is named ``"<Category>/<label>"``; a category's labels are the union of the names in
its label files, in order of first appearance over the shapes (discover order). ``categories`` maps each
category to its label ids; the loss and every accuracy restrict the logits to the shape's category, which is
what inference does (so one joint model over all categories is a shared network with per-category heads).

A `Sample` is one prepared shape with its variants and the tensors one step needs (`Sample.tensors`).
`category_index` and `label_adjacency` are the model metadata gathered from the samples of every process.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from . import datasets
from .graphcut import adjacent_label_ids
from .train_config import TrainConfig, TrainError

if TYPE_CHECKING:
    from .distributed import Dist

__all__ = ["select_shapes", "label_space", "Variant", "Sample", "prepare_samples",
           "category_index", "label_adjacency"]


def select_shapes(config: TrainConfig) -> tuple[list, list, list]:
    """(train, validation, test) shape lists for the config, deterministic. Of a MeshCNN set only its train
    split is used (`datasets.default_split`): its test split stays unseen, as MeshCNN's train.py leaves it."""
    try:
        shapes = datasets.discover(config.dataset)
        shapes = datasets.in_split(shapes, datasets.default_split(shapes, training=True), config.dataset)
    except datasets.DatasetError as exc:
        raise TrainError(str(exc)) from None
    if config.categories:
        known = sorted({s.category for s in shapes})
        unknown = [c for c in config.categories if c not in known]
        if unknown:
            raise TrainError(f"{config.dataset}: no category {', '.join(unknown)} (it has {', '.join(known)})")
        shapes = [s for s in shapes if s.category in config.categories]
    if config.max_shapes is not None:
        # round-robin over categories in discover order, so a few shapes still cover every category
        groups: dict[str, list] = {}
        for s in shapes:
            groups.setdefault(s.category, []).append(s)
        picked = []
        depth = 0
        while len(picked) < config.max_shapes and any(depth < len(g) for g in groups.values()):
            for g in groups.values():
                if depth < len(g) and len(picked) < config.max_shapes:
                    picked.append(g[depth])
            depth += 1
        keep = set(map(id, picked))
        shapes = [s for s in shapes if id(s) in keep]
    test: list = []
    if config.folds is not None:
        try:
            shapes, test = datasets.kfold(shapes, config.folds, config.seed)[config.fold]
        except datasets.DatasetError as exc:
            raise TrainError(f"{config.dataset}: {exc}") from None
    val: list = []
    if config.val_fraction > 0:
        rng = np.random.default_rng([config.seed, 7])
        groups = {}
        for s in shapes:
            groups.setdefault(s.category, []).append(s)
        chosen = set()
        for group in groups.values():
            n_val = int(round(config.val_fraction * len(group)))
            if len(group) >= 2:
                n_val = max(n_val, 1)
            n_val = min(n_val, len(group) - 1)
            for i in rng.permutation(len(group))[:n_val]:
                chosen.add(str(group[i].mesh_path))
        val = [s for s in shapes if str(s.mesh_path) in chosen]
        shapes = [s for s in shapes if str(s.mesh_path) not in chosen]
    if not shapes:
        raise TrainError(f"{config.dataset}: no training shapes left after the selection")
    return shapes, val, test


def label_space(shapes) -> tuple[list[str], dict[str, list[int]], list[list[int]]]:
    """Label names "<Category>/<label>", {category: [label ids]} and colours, from the shapes' label files.

    Colours: each category's labels take `labels.palette` in order, so a category's parts are distinct."""
    from .labels import palette

    per_category: dict[str, list[str]] = {}
    for s in shapes:
        names = per_category.setdefault(s.category, [])
        for name in s.label_names:
            if name not in names:
                names.append(name)
    label_names, categories, colours = [], {}, []
    for cat in sorted(per_category):
        ids = []
        pal = palette(len(per_category[cat]))
        for k, name in enumerate(per_category[cat]):
            ids.append(len(label_names))
            label_names.append(f"{cat}/{name}")
            colours.append([int(v) for v in pal[k]])
        categories[cat] = ids
    return label_names, categories, colours


@dataclass
class Variant:
    """One preparation of a shape: work-mesh features (F_work, C), its pyramid, targets (F_work,) (index into
    the category's labels, -1 unlabelled), face areas (F_work,) and whether the preparation subdivided the
    mesh (`PreparedMesh.subdivided`)."""

    features: torch.Tensor
    pyramid: object
    targets: np.ndarray
    areas: np.ndarray
    subdivided: bool = False


@dataclass
class Sample:
    """One prepared training shape: its variants (variant 0 at the model's own settings) and category."""

    name: str
    category: str
    variants: list
    label_ids: torch.Tensor  # (k,) long, the category's label ids
    adjacent: set = field(default_factory=set)  # {(i, j)}, i < j: label ids that meet on the input mesh
    cache: dict = field(default_factory=dict)

    def tensors(self, k: int, area_weighted: bool, device):
        """(x (1, h, C), neighbours, real (h,), targets (h,), weights (h,), areas (h,)) for variant k."""
        v = self.variants[k]
        key = (k, area_weighted)
        if key not in self.cache:
            p = v.pyramid
            neighbours = [torch.as_tensor(nb, dtype=torch.long, device=device) for nb in p.neighbours]
            real = torch.as_tensor(p.perm >= 0, device=device)
            targets = torch.as_tensor(p.permute(v.targets + 1) - 1, device=device)  # fakes: -1
            w = v.areas / max(v.areas.sum(), 1e-300) * v.areas.size if area_weighted else np.ones_like(v.areas)
            w = np.where(v.targets >= 0, w, 0.0)
            weights = torch.as_tensor(p.permute(w.astype(np.float32)), device=device)
            areas = torch.as_tensor(p.permute(v.areas), device=device)
            perm = torch.as_tensor(p.perm, device=device)
            self.cache[key] = (perm, neighbours, real, targets, weights, areas)
        perm, neighbours, real, targets, weights, areas = self.cache[key]
        padded = torch.cat([v.features, v.features.new_zeros(1, v.features.shape[1])])
        x = padded[perm].unsqueeze(0)  # -1 takes the zero row
        return x, neighbours, real, targets, weights, areas


def prepare_samples(shapes, config: TrainConfig, categories: dict, label_names: list[str], device, log=None,
                    n_variants: int | None = None) -> list[Sample]:
    """Prepare (cached) and load every shape: ``n_variants`` (default ``config.augment``) preparations
    (`prepare.variant_settings`: work faces and pyramid seed k), work-mesh labels; variants that give the
    same work mesh as an earlier one are dropped."""
    from .labels import read_labels
    from .prepare import prepare_mesh, work_labels
    from .read_mesh import load_mesh

    index = {name: i for i, name in enumerate(label_names)}
    samples = []
    for n, shape in enumerate(shapes):
        mesh = load_mesh(shape.mesh_path)
        labels = read_labels(shape.label_path, mesh, seg_base=shape.seg_base)
        ids = categories[shape.category]
        # file label id -> position within the category's label list
        to_local = np.full(len(labels.names), -1, dtype=np.int64)
        for i, name in enumerate(labels.names):
            gid = index.get(f"{shape.category}/{name}")
            if gid is not None:
                to_local[i] = ids.index(gid)
        variants, seen = [], set()
        for k in range(config.augment if n_variants is None else n_variants):
            prepared = prepare_mesh(mesh, config.prep_settings(k))
            if prepared.work_mesh.content_hash in seen and k > 0:
                continue
            seen.add(prepared.work_mesh.content_hash)
            work = work_labels(prepared, labels.labels)
            targets = (np.where(work >= 0, to_local[np.maximum(work, 0)], -1) if to_local.size
                       else np.full_like(work, -1))
            variants.append(Variant(
                features=torch.as_tensor(prepared.features, dtype=torch.float32, device=device),
                pyramid=prepared.pyramid,
                targets=targets,
                areas=prepared.work_mesh.face_areas.astype(np.float64),
                subdivided=prepared.subdivided,
            ))
        samples.append(Sample(name=f"{shape.category}/{shape.shape_id}", category=shape.category,
                              variants=variants, label_ids=torch.as_tensor(ids, dtype=torch.long, device=device),
                              adjacent=adjacent_label_ids(mesh, labels, shape.category, index)))
        if log is not None:
            log(n + 1, len(shapes), samples[-1].name)
    return samples


def category_index(samples: list[Sample], dist: Dist) -> dict:
    """The model's ``category_index`` (`sfcn_core.category`) from the training and validation shapes'
    descriptors (variant 0, the model's own working resolution), gathered from every rank."""
    from .category import build_index, shape_descriptor

    mine = [(s.category, shape_descriptor(s.variants[0].features.cpu().numpy(), s.variants[0].areas).tolist(),
             bool(s.variants[0].subdivided)) for s in samples]
    gathered = dist.all_gather_objects(mine)
    return build_index([d for _, d, _ in gathered], [c for c, _, _ in gathered],
                       subdivided=all(sub for _, _, sub in gathered))


def label_adjacency(samples: list[Sample], dist: Dist) -> list[list[int]]:
    """The model's ``label_adjacency``: the pairs [i, j] (i < j) of label ids that meet somewhere on the
    training and validation shapes of all ranks, sorted (the graph cut's label costs, `pipeline`)."""
    met = set().union(*[s.adjacent for s in samples]) if samples else set()
    gathered = dist.all_gather_objects([list(p) for p in sorted(met)])
    return [list(p) for p in sorted({tuple(p) for p in gathered})]
