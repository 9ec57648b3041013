"""Inference: mesh -> features -> pyramid -> probabilities (F, L) -> graph cut -> labels.

`segment` is the one function the command line, the evaluation and the viewer call. Stages, each timed and
reported through ``progress(stage, fraction)``, with ``cancel()`` checked between them, between the
steps inside them, per chunk of the feature computation and before every move of the cut (one repair,
simplification or forward pass runs to its end):

  features  repairs and simplification to the model's working resolution (`sfcn_core.prepare`) and the
            input channels (the 95, then any extra groups the model reads),
  pyramid   the work mesh's graph pyramid,
  network   one forward pass (eval mode, no gradient) on the permuted features (the model standardises
            them itself), logits restricted to the chosen category's labels, softmax, unpermuted, then
            carried to every triangle of the input mesh through ``to_work``; with ``variants`` N > 1
            (default: the model's ``inference.variants``, `model_variants`) also on preparation variants
            1..N-1 (other work-mesh sizes and pyramids, as training's augmentation), the category logits
            carried to the input triangles averaged before the softmax (test-time augmentation; the
            variants' preparation counts as features and pyramid time),
  graphcut  `graphcut.Refiner` on the input mesh, smoothness from the argument, else the model's
            metadata for the category (`model_smoothness`), else `graphcut.DEFAULT_SMOOTHNESS`; label costs
            from the metadata (`model_label_costs`: label pairs never seen meeting cost more), else Potts;
            a simplified mesh of `band.BAND_MIN_FACES` triangles or more is cut on its work mesh and only a
            band around those boundaries is re-cut at full resolution (`band.band_cut`).

The network: `forward.mesh_logits`, numpy, so a process that segments never imports torch (BENCHMARKS.md,
"Inference without torch").

Labels of a `Segmentation` are ids into its own ``label_names``: the chosen category's labels of the model,
in the model's order, with the model's full names ("Human/head" for a joint model).

Category: given a category, the model of that category alone is preferred over a joint one; with none
given, every model that admits the mesh scores its categories and one choice is made of their scores,
reported with all of them. Both rules live in `sfcn_core.category` (`model_for_category`; `admits`,
`category_scores` and `joint_choice`, which also say whether the choice is confident). When every model scores by its
category index (`category.scores_need_logits` is false for each), only the chosen model's network runs, once.
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import graphcut, label_bank
from .band import BAND_MIN_FACES, band_cut
from .category import admits, category_scores, joint_choice, model_for_category, scores_need_logits
from .errors import Cancelled
from .features import channel_names
from .forward import mesh_logits
from .labels import strip_category
from .mesh import Mesh
from .models import (
    MAX_VARIANTS,
    LoadedModel,
    ModelError,
    bundled_dir,
    bundled_model_paths,
    load_model,
    prep_settings_for,
)
from .prepare import PreparedMesh, prepare_mesh, variant_settings

__all__ = ["Segmentation", "segment", "load_default_models", "load_models", "prep_settings_for",
           "model_smoothness", "model_label_costs", "model_variants", "model_for_category", "network_input",
           "strip_category"]

STAGES = ("features", "pyramid", "network", "graphcut")

@dataclass(eq=False)
class Segmentation:
    """The result of `segment` for a mesh of F triangles and the L labels of the chosen category.

    probabilities: (F, L) float32 softmax over the category's labels; predicted: (F,) int64 arg-max;
    refined: (F,) int64 after the graph cut, or None when it was not run; variants: the number of
    preparations averaged; label_names: [L] str;
    label_ids: [L] the model's label ids of those columns; category: the category used;
    category_scores: {category: probability} of the automatic choice, summing to 1 ({category: 1.0} when
    it was given); category_confident: False when the automatic choice found no category that fits well
    (`category.CategoryChoice`), True when it did or the category was given;
    features: (F, C) float32 work-mesh features carried to the input triangles, named by feature_names
    (the 95 thesis channels, then any extra groups the model reads); seconds: {features,
    pyramid, network, graphcut, total}; smoothness: the graph cut's weight; model: the model used;
    prepared: the `PreparedMesh`; warning: the preparation's warning or None; band: whether its graph cut
    is the band cut of a big simplified mesh (`band.band_cut`) rather than the full-resolution one, for
    `cut` at any smoothness (a viewer's slider) as for the segmentation's own."""

    mesh: Mesh
    probabilities: np.ndarray
    predicted: np.ndarray
    refined: np.ndarray | None
    label_names: list[str]
    label_ids: list[int]
    category: str
    category_scores: dict[str, float]
    seconds: dict[str, float]
    smoothness: float
    model: LoadedModel
    prepared: PreparedMesh
    warning: str | None = None
    variants: int = 1
    category_confident: bool = True
    label_costs: np.ndarray | None = field(default=None, repr=False)  # (L, L) the cut's, None: Potts
    band: bool = False
    _refiner: graphcut.Refiner | None = field(default=None, repr=False)
    _features: np.ndarray | None = field(default=None, repr=False)

    @property
    def feature_names(self) -> tuple[str, ...]:
        return channel_names(self.prepared.settings.features)

    @property
    def features(self) -> np.ndarray:
        """(F, C) float32 the work mesh's features carried to every input triangle (made on first use:
        F x C x 4 bytes, large for a big mesh)."""
        if self._features is None:
            p = self.prepared
            self._features = p.features[p.to_work] if p.simplified else p.features
        return self._features

    @property
    def labels(self) -> np.ndarray:
        """(F,) int64 the final labels: refined where the graph cut ran, else the arg-max."""
        return self.refined if self.refined is not None else self.predicted

    @property
    def refiner(self) -> graphcut.Refiner:
        """The graph cut precomputed for these probabilities (built on first use when graphcut was off)."""
        if self._refiner is None:
            self._refiner = graphcut.Refiner(self.prepared.mesh, self.probabilities, label_costs=self.label_costs)
        return self._refiner

    def cut(self, smoothness: float, cancel: Callable[[], bool] | None = None) -> np.ndarray:
        """(F,) int64 the graph cut of these probabilities at ``smoothness``, made as `segment` made this
        segmentation's: the band cut where ``band`` (the work mesh's cut carried back, a band re-cut at
        full resolution), else the full-resolution `refiner`. ``cancel()`` is checked before every move."""
        p = self.prepared
        if self.band:
            return band_cut(p.mesh, p.work_mesh, p.to_work, self.probabilities, float(smoothness), self.label_costs,
                            cancel=cancel).labels
        return self.refiner.refine(float(smoothness), cancel=cancel)

    def made_by(self, graphcut: bool | None = None, smoothness: float | None = None) -> list[str]:
        """`provenance.made_by` of these labels: the refined ones where ``graphcut`` (None: where the cut ran,
        as `labels` gives them), cut at ``smoothness`` (None: this segmentation's), else the network's."""
        from .provenance import made_by, model_identity

        refined = self.refined is not None if graphcut is None else graphcut
        return made_by(model_identity(self.model.path), self.category, self.category_scores, self.category_confident,
                       (self.smoothness if smoothness is None else smoothness) if refined else None, self.variants)

    def label_counts(self, per_source_face: bool = True) -> dict[str, int]:
        """{label name: number of faces} of the final labels, for every label (zeros included); counted per
        face of the file by default, as the labelled PLY stores them."""
        labels = self.mesh.to_source_faces(self.labels) if per_source_face else self.labels
        counts = np.bincount(labels[labels >= 0], minlength=len(self.label_names))
        return {name: int(c) for name, c in zip(self.label_names, counts)}


def _bank_k(model: LoadedModel, category: str) -> int:
    """The number of nearest bank faces that vote for ``category`` (as the model file was written with)."""
    return next((b["k"] for b in model.metadata.get("label_banks", []) if b["category"] == category), label_bank.K)


# -- models ----------------------------------------------------------------------------------------
_LOADED: dict[tuple, LoadedModel] = {}


def load_models(paths: Sequence | None = None) -> list[LoadedModel]:
    """Load model files (the bundled ones when ``paths`` is None), each once per process while the file
    is unchanged. Raises `ModelError` naming the file, or saying that no bundled model exists."""
    if paths is None:
        paths = bundled_model_paths()
        if not paths:
            raise ModelError(f"{bundled_dir()}: no bundled model "
                             "(train one with `sfcn train` or pass --model)")
    models = []
    for path in paths:
        path = Path(path)
        try:
            stat = path.stat()
            # the name as given too: a model reports the path it was loaded by (a link's, not its target's)
            key = (str(path), str(path.resolve()), stat.st_mtime_ns, stat.st_size)
        except OSError:
            key = None
        if key is not None and key in _LOADED:
            models.append(_LOADED[key])
            continue
        model = load_model(path)
        if key is not None:
            _LOADED[key] = model
        models.append(model)
    return models


def load_default_models() -> list[LoadedModel]:
    """The bundled models of resources/models (see `load_models`)."""
    return load_models(None)


def _where(model: LoadedModel) -> str:
    return model.path or "<model>"


def model_smoothness(model: LoadedModel, category: str) -> float:
    """The graph-cut smoothness the model's metadata gives for ``category``: ``graphcut.by_category``
    where it names the category, else ``graphcut.smoothness``, else `graphcut.DEFAULT_SMOOTHNESS`."""
    settings = model.metadata.get("graphcut", {})
    value = settings.get("by_category", {}).get(category, settings.get("smoothness", graphcut.DEFAULT_SMOOTHNESS))
    try:
        value = float(value)
    except (TypeError, ValueError):
        value = float("nan")
    if not value >= 0:
        raise ModelError(f"{_where(model)}: bad graph-cut smoothness {value!r} for {category} in the metadata")
    return value


def model_label_costs(model: LoadedModel, category: str, label_ids: Sequence[int]) -> np.ndarray | None:
    """The graph cut's label costs (L, L) over ``label_ids`` (a category's): where the metadata has
    ``label_adjacency`` (label pairs that meet on the training shapes) and ``graphcut.unseen_pair_cost``,
    a boundary between two labels that never met costs that much times a boundary between two that did
    (`graphcut.label_costs`); else None, the Potts model."""
    cost = model.metadata.get("graphcut", {}).get("unseen_pair_cost")
    pairs = model.metadata.get("label_adjacency")
    if cost is None or pairs is None:
        return None
    try:
        return graphcut.label_costs(pairs, label_ids, float(cost))
    except (graphcut.GraphCutError, TypeError, ValueError) as exc:
        raise ModelError(f"{_where(model)}: bad graph-cut unseen_pair_cost {cost!r} for {category} in the "
                         f"metadata ({exc})") from None


def model_variants(model: LoadedModel) -> int:
    """How many preparation variants `segment` averages for this model by default: the metadata's
    ``inference.variants`` (chosen by cross-validation, scripts/crossval_report.py), else 1."""
    value = model.metadata.get("inference", {}).get("variants", 1)
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_VARIANTS:
        raise ModelError(f"{_where(model)}: bad inference variants {value!r} in the metadata "
                         f"(expected 1..{MAX_VARIANTS})")
    return value


def network_input(prepared: PreparedMesh, model: LoadedModel) -> np.ndarray:
    """The (F_work, C) array the model reads for a `PreparedMesh` (``prepare_mesh`` at
    `prep_settings_for` the model): the prepared features, or the subset of channels its metadata's
    ``input_channels`` names, in that order. Raises `ModelError` when the channels do not fit."""
    names = channel_names(prepared.settings.features)
    channels = model.metadata.get("input_channels")
    n_in = model.architecture["in_channels"]
    if channels is None or list(channels) == list(names):
        if n_in != prepared.features.shape[1]:
            raise ModelError(f"{_where(model)}: the network takes {n_in} channels, the features have "
                             f"{prepared.features.shape[1]}")
        return prepared.features
    index = {name: k for k, name in enumerate(names)}
    unknown = [c for c in channels if c not in index]
    if unknown:
        raise ModelError(f"{_where(model)}: input channels {unknown[:3]} are not computed by this version")
    return np.ascontiguousarray(prepared.features[:, [index[c] for c in channels]])


def _softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=1, keepdims=True)
    return z


# -- segmentation ----------------------------------------------------------------------------------
def _logits(model: LoadedModel, features: np.ndarray, prepared: PreparedMesh, category: str | None) -> np.ndarray:
    """The model's logits (F_work, L_model) on a prepared mesh (its head for ``category`` where it has one)."""
    logits = mesh_logits(model.weights, model.architecture, features, prepared.pyramid, category=category)
    if logits.shape != (prepared.work_mesh.n_faces, len(model.label_names)):
        raise ModelError(f"{_where(model)}: the network gave logits of shape {logits.shape}, expected "
                         f"({prepared.work_mesh.n_faces}, {len(model.label_names)})")
    return logits


def segment(
    mesh: Mesh,
    model: LoadedModel | Sequence[LoadedModel],
    category: str | None = None,
    graphcut: bool = True,
    smoothness: float | None = None,
    progress: Callable[[str, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    variants: int | None = None,
    band: bool | None = None,
) -> Segmentation:
    """Segment ``mesh`` with ``model`` (one `LoadedModel` or several; see the module doc for the choice).

    ``variants`` > 1 averages the chosen model's category logits, carried to the input triangles, over
    preparation variants 0..variants-1 (`prepare.variant_settings`: other work-mesh sizes and pyramids,
    as training's augmentation draws them) before the softmax; None: the model's `model_variants`.

    ``band``: cut a simplified mesh through its work mesh and re-cut only a band around the boundaries at
    full resolution (`sfcn_core.band.band_cut`); None: for meshes of `band.BAND_MIN_FACES` triangles or
    more; False: always the full-resolution cut. A mesh that was not simplified is always cut in full.

    Returns a `Segmentation`; raises `Cancelled` when ``cancel()`` is true at a check, `ModelError` for a
    model that does not fit (unknown category, wrong channels)."""
    if not isinstance(mesh, Mesh):
        raise ValueError(f"segment expects a Mesh, got {type(mesh).__name__}")
    models = [model] if isinstance(model, LoadedModel) else list(model)
    if not models:
        raise ModelError("no model given")
    if smoothness is not None and not (float(smoothness) >= 0):
        raise ValueError(f"smoothness must be >= 0, got {smoothness}")
    if variants is not None and (int(variants) != variants or variants < 1):
        raise ValueError(f"variants must be an integer >= 1, got {variants}")
    started = time.perf_counter()

    def report(stage: str, fraction: float) -> None:
        if progress is not None:
            progress(stage, float(fraction))

    def check() -> None:
        if cancel is not None and cancel():
            raise Cancelled("cancelled")

    if category is not None:
        chosen, category = model_for_category(models, category)
        candidates = [chosen]
    else:
        candidates = models

    seconds = {"features": 0.0, "pyramid": 0.0, "network": 0.0, "graphcut": 0.0}
    prepared_by_settings: dict[str, PreparedMesh] = {}
    results = []  # (model, prepared, network input (F_work, C), logits (F_work, L_model) or None)
    # the choice reads no logits: run the chosen model's network only, once, with the chosen category's head
    choose_first = category is None and not any(map(scores_need_logits, candidates))
    for k, candidate in enumerate(candidates):
        settings = prep_settings_for(candidate)
        key = json.dumps(settings.to_dict(), sort_keys=True)
        if key not in prepared_by_settings:
            prepared = prepare_mesh(mesh, settings, progress=progress, cancel=cancel)
            seconds["features"] += prepared.seconds["simplify"] + prepared.seconds["features"]
            seconds["pyramid"] += prepared.seconds["pyramid"]
            prepared_by_settings[key] = prepared
        prepared = prepared_by_settings[key]
        check()
        report("network", k / len(candidates))
        t0 = time.perf_counter()
        features = network_input(prepared, candidate)
        logits = None if choose_first else _logits(candidate, features, prepared, category)
        seconds["network"] += time.perf_counter() - t0
        results.append((candidate, prepared, features, logits))

    t0 = time.perf_counter()
    if category is not None:
        chosen, prepared, features, logits = results[0]
        scores, confident = {category: 1.0}, True
    else:
        # a model of meshes of few triangles judges no bigger mesh (unless no other model is left)
        results = [r for r in results if admits(r[0], r[1].subdivided)] or results
        choices = []
        for candidate, prepared, features, logits in results:
            weight = np.bincount(prepared.to_work, weights=mesh.face_areas, minlength=prepared.work_mesh.n_faces)
            choices.append(category_scores(candidate, features, prepared.work_mesh.face_areas, logits, weight))
        k, choice = joint_choice([r[0] for r in results], choices)
        chosen, prepared, features, logits = results[k]
        category, scores, confident = choice.category, choice.scores, choice.confident
        if logits is None or category in chosen.head_categories:  # the choice read the shared layers
            logits = _logits(chosen, features, prepared, category)
    label_ids = list(chosen.categories[category])
    if variants is None:
        variants = model_variants(chosen)
    if variants == 1:
        work_probabilities = _softmax(logits[:, label_ids].astype(np.float64)).astype(np.float32)
        probabilities = np.ascontiguousarray(work_probabilities[prepared.to_work])
    else:
        seconds["network"] += time.perf_counter() - t0
        summed = logits[:, label_ids].astype(np.float64)[prepared.to_work]  # (F, L)
        for k in range(1, variants):
            report("network", k / variants)
            # from the mesh already joined, oriented and placed: not repaired (and warned about) again
            variant = prepare_mesh(prepared.mesh, variant_settings(prep_settings_for(chosen), k), cancel=cancel)
            seconds["features"] += variant.seconds["simplify"] + variant.seconds["features"]
            seconds["pyramid"] += variant.seconds["pyramid"]
            check()
            t0 = time.perf_counter()
            variant_logits = mesh_logits(chosen.weights, chosen.architecture, network_input(variant, chosen),
                                         variant.pyramid, category=category)
            summed += variant_logits[:, label_ids][variant.to_work]
            seconds["network"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        probabilities = _softmax(summed / variants).astype(np.float32)
    if category in chosen.banks:  # a category learnt from a few shapes: their labels too (`label_bank`)
        bank_features, bank_labels = chosen.banks[category]
        mean, std = (np.asarray(chosen.metadata[k], dtype=np.float32) for k in ("input_mean", "input_std"))
        transferred = label_bank.probabilities(bank_features, bank_labels, label_ids, features, mean, std,
                                               _bank_k(chosen, category))
        probabilities = label_bank.combine(probabilities, transferred[prepared.to_work]).astype(np.float32)
    predicted = probabilities.argmax(axis=1).astype(np.int64)
    seconds["network"] += time.perf_counter() - t0
    report("network", 1.0)
    check()

    if smoothness is None:
        smoothness = model_smoothness(chosen, category)
    label_costs = model_label_costs(chosen, category, label_ids)
    seg = Segmentation(
        mesh=mesh, probabilities=probabilities, predicted=predicted, refined=None,
        label_names=[chosen.label_names[i] for i in label_ids], label_ids=label_ids, category=category,
        category_scores=scores, category_confident=bool(confident), seconds=seconds, smoothness=float(smoothness),
        model=chosen, prepared=prepared, warning=prepared.warning, variants=int(variants), label_costs=label_costs,
        band=bool((mesh.n_faces >= BAND_MIN_FACES if band is None else band) and prepared.simplified),
    )
    if graphcut:
        report("graphcut", 0.0)
        t0 = time.perf_counter()
        seg.refined = seg.cut(smoothness, cancel=cancel)  # on the oriented mesh: the cut tells convex from concave
        seconds["graphcut"] = time.perf_counter() - t0
        report("graphcut", 1.0)
        check()
    seconds["total"] = time.perf_counter() - started
    return seg
