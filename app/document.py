"""The open mesh and its named per-face quantities (the Polyscope model), with Qt signals the widgets follow.

The document holds no widgets. A quantity is a name, one value per triangle of `Mesh.faces` and how to show
it; adding one is one call and switching between them recomputes nothing. Everything the segmentation,
graph cut and ground truth produce arrives here and is turned into quantities.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PySide6 import QtCore

# at import, not when a result is first shown: an import there was half of that display's GUI-thread time
from sfcn_core import metrics
from sfcn_core.evaluate import truth_columns, truth_ids

CATEGORICAL = "categorical"
SCALAR = "scalar"

PREDICTED = "predicted labels"
REFINED = "refined labels"
GROUND_TRUTH = "ground truth"
ERRORS_PREDICTED = "errors (predicted)"
ERRORS_REFINED = "errors (refined)"
KEPT_PREFIX = "kept: "  # labels kept for comparison (`Document.keep_labels`)
EDITED = "edited labels"  # the edit mode's labels (`app.editing`), beside predicted and refined
ERRORS_EDITED = "errors (edited)"
CONFIDENCE = "confidence (max probability)"
ENTROPY = "entropy"
AGD = "agd"

ERROR_NAMES = ("correct", "wrong")
ERROR_COLOURS = np.array([[90, 170, 90], [220, 50, 50]], dtype=np.uint8)


@dataclass(frozen=True, eq=False)
class Quantity:
    """One per-face quantity.

    values: (F,) int64 label ids for categorical quantities (-1 = none), float for scalar ones.
    label_names: names of the label ids (categorical). colours: (L, 3) uint8, else `labels.palette`.
    clim: (low, high) colour range for scalars, else the finite min/max. group: "labels" or "features".
    category: the category a kept label quantity's names belong to (`Document.keep_labels`; the others'
    is the document's). made_by: how a kept label quantity was made (`Document.made_by` when it was kept).
    """

    name: str
    values: np.ndarray
    kind: str
    label_names: tuple[str, ...] = ()
    colours: np.ndarray | None = None
    cmap: str = "viridis"
    clim: tuple[float, float] | None = None
    group: str = "labels"
    category: str | None = None
    made_by: tuple[str, ...] = ()

    def colour_range(self) -> tuple[float, float]:
        if self.clim is not None:
            return self.clim
        finite = self.values[np.isfinite(self.values)]
        if finite.size == 0:
            return (0.0, 1.0)
        lo, hi = float(finite.min()), float(finite.max())
        return (lo, hi if hi > lo else lo + 1e-9)


@dataclass
class Comparison:
    """Predicted or refined labels against ground truth, in the model's label ids."""

    accuracy: float  # area of correctly labelled faces over the labelled area
    face_accuracy: float  # share of the labelled faces that are right, each counting once
    precision: np.ndarray  # (L,) area-weighted, nan where the label was never predicted
    recall: np.ndarray  # (L,) area-weighted, nan where the label is absent from the ground truth
    truth_area: np.ndarray  # (L,) fraction of the labelled area per ground-truth label


def compare(predicted: np.ndarray, truth: np.ndarray, mesh, n_labels: int) -> Comparison:
    """Area-weighted and per-face accuracy and area-weighted per-label precision and recall
    (`sfcn_core.metrics`, the rules `sfcn eval` scores by; accuracies nan when no face has a ground-truth
    label); predicted, truth: (F,) label ids of the `Mesh` ``mesh``'s triangles, predictions in
    0..n_labels-1, truth in 0..n_labels (n_labels: a label the model does not know, `match_label_ids`;
    -1 = unlabelled)."""
    if predicted.shape != (mesh.n_faces,) or truth.shape != (mesh.n_faces,):
        raise ValueError(f"expected (F,) labels with F = {mesh.n_faces}, got {predicted.shape} and {truth.shape}")
    areas = mesh.face_areas
    # one more row for the ground-truth labels the model does not know: labelled, never predicted
    confusion = metrics.confusion_matrix(predicted, truth, n_labels + 1, areas)
    precision, recall = metrics.precision_recall(confusion)
    truth_area = confusion.sum(axis=1)[:n_labels]
    total = confusion.sum()
    return Comparison(
        accuracy=metrics.area_accuracy(mesh, predicted, truth),
        face_accuracy=metrics.face_accuracy(predicted, truth),
        precision=precision[:n_labels],
        recall=recall[:n_labels],
        truth_area=truth_area / total if total > 0 else truth_area,
    )


def match_label_ids(truth: np.ndarray, truth_names, model_names, category: str | None = None) -> np.ndarray:
    """Ground-truth ids (F,) re-expressed in the segmentation's label ids, matched by name as `sfcn eval`
    matches them (`sfcn_core.evaluate.truth_ids`: "head" is "Human/head" of a Human shape).

    Ground-truth labels the model does not know become ``len(model_names)`` (never equal to a prediction,
    so they count as wrong, as in `sfcn eval`; -1 stays unlabelled)."""
    return truth_ids(truth, list(truth_names), list(model_names), category or "")


def summaries(probabilities: np.ndarray, features: np.ndarray | None) -> dict:
    """What `Document.set_segmentation` derives from a segmentation's arrays: ``confidence`` (F,) (max
    probability), ``entropy`` (F,) and ``feature_ranges`` (the shared colour range of each histogram
    descriptor). Apart so a job's thread can make it (on millions of faces it is seconds of numpy, which
    would freeze the GUI thread): `app.compute.segment` attaches it to its result as ``summaries``."""
    probs = np.asarray(probabilities, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        entropy = -np.sum(np.where(probs > 0, probs * np.log(probs), 0.0), axis=1)
    ranges = {} if features is None else feature_ranges(features)
    return {"confidence": probs.max(axis=1), "entropy": entropy, "feature_ranges": ranges}


def feature_ranges(features: np.ndarray) -> dict[str, tuple[float, float]]:
    """The colour range of each histogram descriptor of features (F, C), one per descriptor so that
    neighbouring bins compare by colour."""
    return {"shape_context": (0.0, float(max(features[:, 1:31].max(), 1e-9))),
            "spin_image": (0.0, float(max(features[:, 31:95].max(), 1e-9)))}


@dataclass
class GroundTruth:
    path: str
    labels: np.ndarray  # (F,) int64 in the file's ids, -1 = unlabelled
    names: list[str] = field(default_factory=list)
    about: tuple[str, ...] = ()  # how the file was read and what made its labels (`sfcn_core.labels.Labels`)


class Document(QtCore.QObject):
    """The open mesh, its quantities, the segmentation, the ground truth and the picked face."""

    meshChanged = QtCore.Signal()
    quantitiesChanged = QtCore.Signal()  # a quantity was added, removed or replaced
    currentChanged = QtCore.Signal(str)  # the shown quantity ("" = plain surface)
    pickedChanged = QtCore.Signal(int)  # -1 = nothing picked
    segmentationChanged = QtCore.Signal()
    groundTruthChanged = QtCore.Signal()
    comparisonChanged = QtCore.Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.mesh = None
        self.quantities: dict[str, Quantity] = {}
        self.current = ""
        self.picked = -1
        self.features: np.ndarray | None = None  # (F, C) float32, the 95 thesis channels first
        self.segmentation = None  # sfcn_core.pipeline.Segmentation
        self.probabilities: np.ndarray | None = None  # (F, L)
        self.label_names: list[str] = []
        self.predicted: np.ndarray | None = None  # (F,)
        self.refined: np.ndarray | None = None  # (F,)
        self.smoothness: float | None = None
        self.category: str | None = None
        self.ground_truth: GroundTruth | None = None
        self.comparison: dict[str, Comparison] = {}
        self.edited: np.ndarray | None = None  # (F,) the edit session's labels, ids of edited_names
        self.edited_names: list[str] = []

    # -- mesh ------------------------------------------------------------------------------
    def set_mesh(self, mesh) -> None:
        """A new mesh replaces everything that belonged to the old one."""
        self.mesh = mesh
        self.quantities = {}
        self.current = ""
        self.picked = -1
        self.features = None
        self.segmentation = None
        self.probabilities = None
        self.label_names = []
        self.predicted = None
        self.refined = None
        self.category = None
        self.ground_truth = None
        self.comparison = {}
        self.edited = None
        self.edited_names = []
        self.meshChanged.emit()
        self.quantitiesChanged.emit()
        self.currentChanged.emit("")
        self.pickedChanged.emit(-1)

    def _check_per_face(self, values: np.ndarray, what: str) -> np.ndarray:
        values = np.asarray(values)
        if self.mesh is None:
            raise ValueError("no mesh is open")
        if values.ndim != 1 or values.shape[0] != self.mesh.n_faces:
            raise ValueError(f"{what}: expected shape ({self.mesh.n_faces},), got {values.shape}")
        return values

    # -- quantities ------------------------------------------------------------------------
    def add_quantity(self, name: str, values, kind: str, *, label_names=(), colours=None, clim=None,
                     group: str = "labels", category: str | None = None, made_by=(), emit: bool = True) -> Quantity:
        """Add or replace the quantity ``name``; values: (F,)."""
        if kind not in (CATEGORICAL, SCALAR):
            raise ValueError(f"kind must be '{CATEGORICAL}' or '{SCALAR}', got {kind!r}")
        values = self._check_per_face(values, name)
        values = np.asarray(values, dtype=np.int64 if kind == CATEGORICAL else np.float32)  # no copy if it fits
        q = Quantity(name, values, kind, tuple(label_names), colours, clim=clim, group=group, category=category,
                     made_by=tuple(made_by))
        self.quantities[name] = q
        if emit:
            self.quantitiesChanged.emit()
            if name == self.current:
                self.currentChanged.emit(name)
        return q

    def set_current(self, name: str) -> None:
        if name and name not in self.quantities:
            raise KeyError(f"no quantity named {name!r}")
        self.current = name
        self.currentChanged.emit(name)

    def names(self, group: str | None = None) -> list[str]:
        return [n for n, q in self.quantities.items() if group is None or q.group == group]

    # -- features --------------------------------------------------------------------------
    def set_features(self, features: np.ndarray, names=None, ranges=None) -> None:
        """features: (F, C) float32, channels named by ``names`` (default `sfcn_core.features.CHANNEL_NAMES`,
        the 95 thesis channels, which always come first); each channel becomes a scalar quantity (a column
        view: no copy until it is shown). ``ranges``: `summaries`' feature_ranges, made here when None."""
        from sfcn_core.features import CHANNEL_NAMES

        names = CHANNEL_NAMES if names is None else tuple(names)
        if (self.mesh is None or features.shape != (self.mesh.n_faces, len(names))
                or names[:len(CHANNEL_NAMES)] != CHANNEL_NAMES):
            raise ValueError(f"features: expected shape ({self.mesh and self.mesh.n_faces}, {len(names)}) with the "
                             f"{len(CHANNEL_NAMES)} thesis channels first, got {features.shape}")
        self.features = features
        # histogram bins share one range per descriptor so neighbouring bins compare by colour
        if ranges is None:
            ranges = feature_ranges(features)
        for k, name in enumerate(names):
            clim = ranges.get(name.split("[", 1)[0])
            self.add_quantity(name, features[:, k], SCALAR, clim=clim, group="features", emit=False)
        self.quantitiesChanged.emit()

    # -- segmentation ----------------------------------------------------------------------
    def set_segmentation(self, seg) -> None:
        """seg: a `sfcn_core.pipeline.Segmentation` (probabilities (F, L), predicted, refined, label_names,
        features, ...)."""
        probs = np.asarray(seg.probabilities, dtype=np.float32)
        if self.mesh is None or probs.ndim != 2 or probs.shape[0] != self.mesh.n_faces:
            raise ValueError(f"probabilities: expected shape ({self.mesh and self.mesh.n_faces}, L), got {probs.shape}")
        self.segmentation = seg
        self.probabilities = probs
        self.label_names = list(seg.label_names)
        self.category = getattr(seg, "category", None)
        self.smoothness = getattr(seg, "smoothness", None) if seg.refined is not None else None
        self.predicted = self._check_per_face(seg.predicted, PREDICTED).astype(np.int64)
        features = getattr(seg, "features", None)
        made = getattr(seg, "summaries", None) or summaries(probs, features)  # a job's thread may have made it
        if features is not None:
            self.set_features(np.asarray(features), getattr(seg, "feature_names", None), made["feature_ranges"])
        names = tuple(self.label_names)
        colours = self.label_colours()
        self.add_quantity(PREDICTED, self.predicted, CATEGORICAL, label_names=names, colours=colours, emit=False)
        self.add_quantity(CONFIDENCE, made["confidence"], SCALAR, clim=(0.0, 1.0), emit=False)
        self.add_quantity(ENTROPY, made["entropy"], SCALAR, clim=(0.0, float(np.log(max(probs.shape[1], 2)))),
                          emit=False)
        if seg.refined is not None:
            self.refined = self._check_per_face(seg.refined, REFINED).astype(np.int64)
            self.add_quantity(REFINED, self.refined, CATEGORICAL, label_names=names, colours=colours, emit=False)
        else:
            self.refined = None
            self.quantities.pop(REFINED, None)
            self.quantities.pop(ERRORS_REFINED, None)
        self._update_comparison(emit=False)
        self.quantitiesChanged.emit()
        self.segmentationChanged.emit()
        self.comparisonChanged.emit()
        if self.current in self.quantities:
            self.currentChanged.emit(self.current)

    def set_refined(self, refined, smoothness: float | None = None) -> None:
        """Graph-cut labels (F,) from the slider, ids of this segmentation's labels; None removes them
        (graph cut off)."""
        if refined is not None:
            refined = self._check_per_face(refined, REFINED).astype(np.int64)
            if refined.size and (refined.min() < 0 or refined.max() >= len(self.label_names)):
                # a cut of another segmentation (another category's labels) must never show under this one
                raise ValueError(f"refined labels: expected ids 0..{len(self.label_names) - 1} of the "
                                 f"segmentation's labels, got {refined.min()}..{refined.max()}")
        self.smoothness = smoothness
        if refined is None:
            self.refined = None
            for name in (REFINED, ERRORS_REFINED):
                self.quantities.pop(name, None)
            if self.current in (REFINED, ERRORS_REFINED):
                self.current = PREDICTED if PREDICTED in self.quantities else ""
        else:
            self.refined = refined
            self.add_quantity(REFINED, self.refined, CATEGORICAL, label_names=tuple(self.label_names),
                              colours=self.label_colours(), emit=False)
        self._update_comparison(emit=False)
        self.quantitiesChanged.emit()
        self.comparisonChanged.emit()
        self.currentChanged.emit(self.current)
        self.segmentationChanged.emit()

    def set_edited(self, labels, names=(), colours=None, refresh_view: bool = True) -> None:
        """The edit mode's labels (F,) (ids of ``names``, -1 = unlabelled; ``colours`` (n, 3) uint8 per id) as
        the quantity EDITED, compared with the ground truth by name like the others; None removes them.
        Cheap enough to call on every brush dab: one quantity and one comparison are rebuilt.
        ``refresh_view`` False: no `currentChanged` (the caller recolours the view's changed faces itself)."""
        if labels is None:
            self.edited, self.edited_names = None, []
            for name in (EDITED, ERRORS_EDITED):
                self.quantities.pop(name, None)
            self.comparison.pop(EDITED, None)
            if self.current in (EDITED, ERRORS_EDITED):
                self.current = next((n for n in (REFINED, PREDICTED) if n in self.quantities), "")
            self.quantitiesChanged.emit()
            self.comparisonChanged.emit()
            self.currentChanged.emit(self.current)
            return
        labels = self._check_per_face(labels, EDITED).astype(np.int64)
        added = EDITED not in self.quantities
        self.edited, self.edited_names = labels, [str(n) for n in names]
        self.add_quantity(EDITED, labels, CATEGORICAL, label_names=tuple(self.edited_names), colours=colours,
                          emit=False)
        self._compare_edited()
        if added or (ERRORS_EDITED in self.quantities) != (self.ground_truth is not None):
            self.quantitiesChanged.emit()
        self.comparisonChanged.emit()
        if self.current in (EDITED, ERRORS_EDITED) and (refresh_view or self.current == ERRORS_EDITED):
            self.currentChanged.emit(self.current)

    def _compare_edited(self) -> None:
        """The edited labels' errors quantity and `Comparison` (ground truth matched to their names)."""
        gt, labels = self.ground_truth, self.edited
        if gt is None or labels is None:
            self.quantities.pop(ERRORS_EDITED, None)
            self.comparison.pop(EDITED, None)
            return
        n = len(self.edited_names)
        truth = match_label_ids(gt.labels, gt.names, self.edited_names, self.category)  # unknown names: n
        wrong = np.where(truth >= 0, (labels != truth).astype(np.int64), -1)
        self.add_quantity(ERRORS_EDITED, wrong, CATEGORICAL, label_names=ERROR_NAMES, colours=ERROR_COLOURS,
                          emit=False)
        # an unlabelled edited face is wrong wherever the truth has a label: id n + 1 is in no truth
        comp = compare(np.where(labels >= 0, labels, n + 1), truth, self.mesh, n + 1)
        self.comparison[EDITED] = Comparison(comp.accuracy, comp.face_accuracy, comp.precision[:n],
                                             comp.recall[:n], comp.truth_area[:n])

    def keep_labels(self) -> str:
        """A copy of the label quantity an export would write (`shown_label_quantity`: the shown one, else
        the refined labels...) under a name of its own, "kept: <quantity>, <model>, <category>" (numbered
        where that is taken), which later segmentations leave alone: another model's or category's labels
        are then compared with it side by side, as with the ground truth. Returns the name. Raises
        `ValueError` where there are no labels."""
        q = self.shown_label_quantity()
        if q is None:
            raise ValueError("no labels to keep: Segment first, or load ground truth")
        seg = self.segmentation
        path = getattr(seg, "model_path", None) or getattr(getattr(seg, "model", None), "path", None)
        ours = q.name != GROUND_TRUTH and not q.name.startswith(KEPT_PREFIX)  # made by this segmentation
        made_by = [Path(path).stem] if path and ours else []
        if self.category and ours:
            made_by.append(self.category)
        base = q.name if q.name.startswith(KEPT_PREFIX) else ", ".join([f"{KEPT_PREFIX}{q.name}", *made_by])
        name, k = base, 1
        while name in self.quantities:
            k += 1
            name = f"{base} ({k})"
        category = q.category or (self.category if ours else None)
        self.add_quantity(name, q.values.copy(), CATEGORICAL, label_names=q.label_names, colours=q.colours,
                          category=category, made_by=self.made_by(q))
        return name

    def made_by(self, q: Quantity) -> list[str]:
        """The lines an export of the label quantity ``q`` carries (`sfcn_core.labels.write_labels`'
        ``made_by``): for predicted and refined labels the segmentation's (model, category, and the graph cut
        at the slider's smoothness, or none), for the ground truth the file it was read from, for edited
        labels that they were edited by hand, for kept ones what they were made by when kept."""
        from sfcn_core import __version__

        seg = self.segmentation
        if q.name in (PREDICTED, REFINED) and seg is not None:
            return list(seg.made_by(q.name == REFINED, self.smoothness if q.name == REFINED else None))
        if q.name == GROUND_TRUTH and self.ground_truth is not None:
            return [f"sfcn {__version__}", f"ground truth read from {Path(self.ground_truth.path).name}"]
        if q.name == EDITED:
            from .editing import edited_made_by

            return edited_made_by()
        return list(q.made_by)

    def agreement(self, first: str, second: str) -> float | None:
        """The share of the surface area where the label quantities ``first`` and ``second`` give labels of
        the same name (without their category: "Human/head" and "head" agree), over the faces both label;
        None unless both are label quantities (or no face is labelled by both)."""
        from sfcn_core.labels import strip_category

        a, b = self.quantities.get(first), self.quantities.get(second)
        if a is None or b is None or a.kind != CATEGORICAL or b.kind != CATEGORICAL or self.mesh is None:
            return None
        # each quantity's ids as ids of one list of names, -1 where unlabelled
        names = sorted({strip_category(n) for n in (*a.label_names, *b.label_names)})
        ids = [np.array([names.index(strip_category(n)) for n in q.label_names] + [-1], dtype=np.int64)
               for q in (a, b)]
        first_ids, second_ids = (table[np.where(q.values >= 0, q.values, -1)] for table, q in zip(ids, (a, b)))
        both = (first_ids >= 0) & (second_ids >= 0)
        area = self.mesh.face_areas
        total = float(area[both].sum())
        return float(area[both & (first_ids == second_ids)].sum()) / total if total > 0 else None

    def shown_labels(self) -> tuple[np.ndarray, list[str]] | None:
        """The labels an export writes: the shown label quantity if it is one, else refined, else predicted,
        else the ground truth. (F,) ids and their names."""
        q = self.shown_label_quantity()
        return None if q is None else (q.values, list(q.label_names))

    def shown_label_quantity(self) -> Quantity | None:
        """The `Quantity` of `shown_labels` (its colours are the ones an export writes)."""
        q = self.quantities.get(self.current)
        if q is not None and q.kind == CATEGORICAL and (q.name in (PREDICTED, REFINED, GROUND_TRUTH, EDITED)
                                                        or q.name.startswith(KEPT_PREFIX)):
            return q
        for name in (REFINED, PREDICTED, GROUND_TRUTH):
            if name in self.quantities:
                return self.quantities[name]
        return None

    def label_colours(self) -> np.ndarray | None:
        """(L, 3) uint8 colours of the segmentation's labels where there is a ground truth: each label the
        colour its ground-truth label of the same name has in the file's palette (the ground truth keeps its
        colours whatever is segmented, and the two views compare colour for colour), the others palette
        colours the ground truth does not use. None without a ground truth: the palette by id."""
        gt = self.ground_truth
        if gt is None or not self.label_names:
            return None
        from sfcn_core.labels import palette

        n_truth, n_labels = len(gt.names), len(self.label_names)
        columns = truth_columns(self.label_names, gt.names, self.category or "")  # file id -> model id, -1
        table = palette(n_truth + n_labels)
        colours = np.empty((n_labels, 3), np.uint8)
        matched = np.zeros(n_labels, bool)
        for j in range(n_truth)[::-1]:  # (a few labels) the first file label of a name wins
            if columns[j] >= 0:
                colours[columns[j]] = table[j]
                matched[columns[j]] = True
        colours[~matched] = table[n_truth:n_truth + int((~matched).sum())]
        return colours

    # -- ground truth ----------------------------------------------------------------------
    def set_ground_truth(self, path: str, labels: np.ndarray, names, about=()) -> None:
        """The ground truth read from ``path``: labels (F,) ids of ``names``; ``about``: lines on how the file
        was read and what made its labels (a `.seg`'s base rule, a labelled PLY's `made_by`)."""
        labels = self._check_per_face(labels, GROUND_TRUTH).astype(np.int64)
        self.ground_truth = GroundTruth(str(path), labels, list(names), tuple(about))
        self._update_comparison(emit=False)
        self.quantitiesChanged.emit()
        self.groundTruthChanged.emit()
        self.comparisonChanged.emit()
        if self.current in self.quantities:
            self.currentChanged.emit(self.current)

    def truth_in_model_ids(self) -> np.ndarray | None:
        """(F,) ground truth in the model's label ids (or the file's where there is no model yet)."""
        if self.ground_truth is None:
            return None
        if not self.label_names:
            return self.ground_truth.labels
        return match_label_ids(self.ground_truth.labels, self.ground_truth.names, self.label_names, self.category)

    def _update_comparison(self, emit: bool = True) -> None:
        self.comparison = {}
        gt = self.ground_truth
        if gt is None:
            return
        truth = self.truth_in_model_ids()
        # shown as the file has it, in its palette, whatever is segmented: the segmentation's labels take
        # the colours of the ground truth's (`label_colours`), so the two views compare colour for colour
        if GROUND_TRUTH not in self.quantities or self.quantities[GROUND_TRUTH].values is not gt.labels:
            self.add_quantity(GROUND_TRUTH, gt.labels, CATEGORICAL, label_names=tuple(gt.names), emit=False)
        colours = self.label_colours()
        for name in (PREDICTED, REFINED):
            q = self.quantities.get(name)
            if q is not None and (q.colours is None or colours is None or not np.array_equal(q.colours, colours)):
                self.add_quantity(name, q.values, CATEGORICAL, label_names=q.label_names, colours=colours, emit=False)
        n_labels = max(len(self.label_names), 1)
        for source, errors_name in ((PREDICTED, ERRORS_PREDICTED), (REFINED, ERRORS_REFINED)):
            labels = self.predicted if source == PREDICTED else self.refined
            if labels is None:
                self.quantities.pop(errors_name, None)
                continue
            wrong = np.where(truth >= 0, (labels != truth).astype(np.int64), -1)
            self.add_quantity(errors_name, wrong, CATEGORICAL, label_names=ERROR_NAMES, colours=ERROR_COLOURS,
                              emit=False)
            self.comparison[source] = compare(labels, truth, self.mesh, n_labels)
        self._compare_edited()
        if emit:
            self.quantitiesChanged.emit()
            self.comparisonChanged.emit()

    # -- picking ---------------------------------------------------------------------------
    def set_picked(self, face: int) -> None:
        if self.mesh is None or not (-1 <= face < self.mesh.n_faces):
            face = -1
        self.picked = int(face)
        self.pickedChanged.emit(self.picked)
