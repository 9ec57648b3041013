"""Corrections by strokes: one segmentation refined under scribbled faces that are hard constraints.

A stroke is a set of faces the user painted with one label. `Corrector.refine(faces, labels, smoothness)`
returns a labelling in which every scribbled face has its label and the stroke's label has spread to the
part the user means, up to the boundary they would draw, not just over the painted faces. It is the
graph cut of `sfcn_core.graphcut` (the same energy: data term from the probabilities, smoothness term over
the face adjacency) with two changes:

1. **Hard constraints.** At a scribbled face every other label costs ``BIG`` (finite, larger than any
   labelling's whole energy, so no move ever pays it: the expansion moves stay exact min-cuts).

2. **Spread.** A stroke is a connected group of scribbled faces of one label k. One multi-source search
   (`scipy.sparse.csgraph.dijkstra` from every scribbled face, stopped at ``PART_LIMIT * REACH``) gives each
   face its nearest stroke and the distance d to it over the face adjacency graph, each step costing::

       w_pq = LENGTH_WEIGHT * |centroid_p - centroid_q| / sqrt(total area)
            + CREASE_WEIGHT * theta'_pq          (normal angle in radians; convex turns count CONVEX_CREASE)
            + PROBABILITY_WEIGHT * |P_p - P_q|_1 / 2           (the network's probabilities)

   so the distance stays small inside a smooth region the network sees as one thing and grows across
   concave creases (where parts meet: the minima rule) and across the network's own boundaries. Each face
   is claimed by its nearest stroke only (strokes of different labels do not pile up; a later stroke wins
   the faces nearer to it). The data term of the stroke's label k on a claimed face is lowered by::

       bias * clip((REACH - d) / (REACH - CORE), 0, 1)  +  MARGIN * max(that clip, [face in the part])

   nats per unit area. ``bias`` is what the stroke says about the network: how much worse k was than the
   best label on the stroke's faces (their `BIAS_QUANTILE`); near the stroke, faces with the same error
   flip. "The part" is the plain cut's connected region (one label) under the stroke: the region the user
   pointed into; there k gains only ``MARGIN``, so what flips is where the network hesitated between the
   two, and the smoothness term puts the new boundary on the cheapest cut nearby (concave creases).

The cut runs only on the faces the spread reaches (plus the scribbled ones), the rest fixed at the plain
refinement at that smoothness (cached per smoothness): their edges into the window enter the window's data
term, so the window's cut is exact for the whole energy with the outside fixed. That keeps a stroke local
(faces far away in other parts do not change) and fast on big meshes. As the pipeline's cut, all of it runs
on the mesh's surface (`repair.surface_of`: T-junction cracks closed, repeated triangles and debris left
out), each face taking the answer of the surface triangle it stands for.

The constants were chosen with the bench's simulated user (bench/bench_corrections.py) on PSB and
SCAPE/FAUST shapes other than those it reports (BENCHMARKS.md, "Corrections by strokes"); the results
moved little under the variations tried there.

Entry points: `Corrector` (precomputes the costs, the distance graph and the plain refinements),
`CorrectionError`. Scribble files (the `sfcn segment --scribbles` input) are read and written by
`sfcn_core.scribbles`.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from . import graphcut
from .errors import SFCNError
from .repair import surface_of

__all__ = ["Corrector", "CorrectionError", "REACH", "CORE", "LENGTH_WEIGHT", "CREASE_WEIGHT", "CONVEX_CREASE",
           "PROBABILITY_WEIGHT", "MARGIN", "PART_LIMIT", "BIAS_QUANTILE"]

REACH = 1.0  # the distance at which a stroke's spread ends (the weights below are in these units)
CORE = 0.5  # up to this distance the stroke's label gets its full correction, then less, to none at REACH
LENGTH_WEIGHT = 1.0  # per sqrt(total area) of surface walked
CREASE_WEIGHT = 1.0  # per radian of concave normal turn (parts meet in valleys)
CONVEX_CREASE = 0.1  # the share of a convex turn (around a finger, over a ridge) that counts
PROBABILITY_WEIGHT = 0.5  # per unit of total-variation distance between probability rows
MARGIN = 0.7  # nats per unit area the stroke's label gains beyond the network's error, over its whole part
PART_LIMIT = 3.0  # how far (in REACH) the plain cut's part under a stroke takes the margin
BIAS_QUANTILE = 0.5  # of the stroke faces' error: the correction a stroke spreads


def _first_of_group(group: np.ndarray, n_groups: int) -> np.ndarray:
    """(G,) the first index of each group id 0..G-1 in ``group`` (S,)."""
    first = np.full(n_groups, -1, dtype=np.int64)
    first[group[::-1]] = np.arange(group.size)[::-1]
    return first


class CorrectionError(SFCNError, ValueError):
    """The one error of this module: strokes or probabilities of the wrong shape or out of range."""


def _as_index_array(values, name: str) -> np.ndarray:
    values = np.asarray(values)
    if values.ndim != 1:
        raise CorrectionError(f"{name} must be a 1-D array, got shape {values.shape}")
    if values.size == 0:
        return values.astype(np.int64)
    if not np.issubdtype(values.dtype, np.integer):
        raise CorrectionError(f"{name} must be integers, got {values.dtype}")
    return values.astype(np.int64)


class Corrector:
    """Constrained refinement of one segmentation: strokes (scribbled faces with labels) are hard constraints
    and spread to the part a user means.

    Args:
        mesh: the `Mesh` the probabilities are on (the mesh `graphcut.Refiner` takes: a `Segmentation`'s
            ``prepared.mesh``, in the same triangle order as ``Segmentation.mesh``).
        probabilities: (F, L) per-face label probabilities.
        label_costs: (L, L) metric label costs for the cut (`graphcut.label_costs`), or None (Potts).
        n_labels: >= L; ids L..n_labels-1 are labels the user added: no probability anywhere, only strokes
            give them (they cost 1 against every label in the cut).
    """

    def __init__(self, mesh, probabilities, label_costs=None, n_labels=None, *, _on_surface=False):
        probabilities = np.asarray(probabilities, dtype=np.float64)
        if probabilities.ndim != 2 or probabilities.shape[0] != mesh.n_faces or probabilities.shape[1] < 1:
            raise CorrectionError(f"probabilities must be (F, L) with F = {mesh.n_faces}, "
                                  f"got shape {probabilities.shape}")
        n_network = probabilities.shape[1]
        n_labels = n_network if n_labels is None else int(n_labels)
        if n_labels < n_network:
            raise CorrectionError(f"n_labels must be >= {n_network} (the probabilities' labels), got {n_labels}")
        self.mesh = mesh
        self.n_labels = n_labels
        self.n_faces = int(mesh.n_faces)
        # the strokes are cut on the mesh's surface, as `graphcut.Refiner` cuts (`repair.surface_of`): a
        # corrector of the surface does the work, and each face takes the answer of the triangle it stands for
        surface = None if _on_surface else surface_of(mesh)
        self._surface = None if surface is None or surface.mesh is mesh else surface
        if self._surface is not None:
            self._inner = Corrector(surface.mesh, probabilities[surface.parent], label_costs, n_labels,
                                    _on_surface=True)
            return
        try:
            self._refiner = graphcut.Refiner(mesh, probabilities, label_costs=label_costs)
        except graphcut.GraphCutError as exc:
            raise CorrectionError(str(exc)) from None
        extended = np.zeros((self.n_faces, n_labels))
        extended[:, :n_network] = probabilities
        self._unary = graphcut.unary_costs(mesh, extended)  # (F, n_labels); added labels at the floor's cost
        # the data term's per-face weight (area / unit area): unary_costs of a constant e^-1 is exactly it
        self._weight = graphcut.unary_costs(mesh, np.full((self.n_faces, 1), np.exp(-1.0)))[:, 0]  # (F,)
        self._pairs = np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)  # (A, 2)
        self._costs = graphcut.smoothness_costs(mesh)  # (A,)
        costs = np.ones((n_labels, n_labels))
        if label_costs is not None:
            costs[:n_network, :n_network] = np.asarray(label_costs, dtype=np.float64)
        np.fill_diagonal(costs, 0.0)  # added labels cost 1 against all: still a metric (network's are in [1, 2])
        self._label_costs = costs
        self._network_labels = self._refiner.considered  # labels the plain cut uses
        # the spread's search graph: the face adjacency both ways as CSR, weighted by the step costs
        step = self._step_costs(mesh, probabilities)  # (A,)
        a, b = self._pairs[:, 0], self._pairs[:, 1]
        self._steps = scipy.sparse.csr_matrix((np.r_[step, step], (np.r_[a, b], np.r_[b, a])),
                                              shape=(self.n_faces,) * 2)
        self._plain: dict[float, np.ndarray] = {}
        self._parts: dict[float, np.ndarray] = {}

    @classmethod
    def from_segmentation(cls, segmentation, n_labels=None) -> Corrector:
        """The corrector of a `pipeline.Segmentation`: its prepared mesh, probabilities and label costs; its
        refined labels (the cut `segment` made: the band cut of a big mesh) are taken as the plain cut at
        its smoothness, so build it while ``refined`` is still the pipeline's (before replacing it by a
        correction). At another smoothness the plain cut is the full-resolution one."""
        corrector = cls(segmentation.prepared.mesh, segmentation.probabilities, segmentation.label_costs, n_labels)
        if segmentation.refined is not None and np.shape(segmentation.refined) == (corrector.n_faces,):
            refined = np.array(segmentation.refined, dtype=np.int64)
            if corrector._surface is None:
                corrector._plain[float(segmentation.smoothness)] = refined
            else:
                corrector._inner._plain[float(segmentation.smoothness)] = refined[corrector._surface.parent]
        return corrector

    @staticmethod
    def _step_costs(mesh, probabilities) -> np.ndarray:
        """w_pq (A,) of the spread's distance (module docstring), > 0."""
        pairs = np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)
        centroids = mesh.face_centroids
        length = np.linalg.norm(centroids[pairs[:, 0]] - centroids[pairs[:, 1]], axis=1)
        length = length / np.sqrt(max(float(mesh.total_area), 1e-300))
        theta = np.asarray(mesh.face_adjacency_angle, dtype=np.float64)
        theta = np.where(mesh.face_adjacency_convex, theta * CONVEX_CREASE, theta)
        rows = probabilities / np.maximum(probabilities.sum(axis=1, keepdims=True), 1e-300)
        change = 0.5 * np.abs(rows[pairs[:, 0]] - rows[pairs[:, 1]]).sum(axis=1)
        step = LENGTH_WEIGHT * length + CREASE_WEIGHT * theta + PROBABILITY_WEIGHT * change
        return step + 1e-9  # csgraph reads an explicit zero as an edge only sometimes: keep every step > 0

    def plain(self, smoothness: float) -> np.ndarray:
        """(F,) int64 the refinement with no strokes (`graphcut.Refiner.refine`), cached per smoothness."""
        if self._surface is not None:
            return self._inner.plain(smoothness)[self._surface.stands_for]
        key = float(smoothness)
        if key not in self._plain:
            try:
                self._plain[key] = self._refiner.refine(key)
            except graphcut.GraphCutError as exc:
                raise CorrectionError(str(exc)) from None
        return self._plain[key]

    def parts(self, smoothness: float) -> np.ndarray:
        """(F,) int64 the connected part of the plain refinement (`plain`) each face is in."""
        if self._surface is not None:
            return self._inner.parts(smoothness)[self._surface.stands_for]
        key = float(smoothness)
        if key not in self._parts:
            plain = self.plain(key)
            a, b = self._pairs[:, 0], self._pairs[:, 1]
            same = plain[a] == plain[b]
            graph = scipy.sparse.coo_matrix((np.ones(same.sum()), (a[same], b[same])), shape=(self.n_faces,) * 2)
            self._parts[key] = scipy.sparse.csgraph.connected_components(graph, directed=False)[1].astype(np.int64)
        return self._parts[key]

    def _check(self, faces, labels) -> tuple[np.ndarray, np.ndarray]:
        faces = _as_index_array(faces, "faces")
        labels = _as_index_array(labels, "labels")
        if faces.shape != labels.shape:
            raise CorrectionError(f"faces and labels must have the same length, got {faces.size} and {labels.size}")
        if faces.size and (faces.min() < 0 or faces.max() >= self.n_faces):
            raise CorrectionError(f"scribbled faces must be in 0..{self.n_faces - 1}, "
                                  f"got {faces.min()}..{faces.max()}")
        if labels.size and (labels.min() < 0 or labels.max() >= self.n_labels):
            raise CorrectionError(f"stroke labels must be in 0..{self.n_labels - 1}, "
                                  f"got {labels.min()}..{labels.max()}")
        # the last entry for a face wins
        last = faces.size - 1 - np.unique(faces[::-1], return_index=True)[1]
        return faces[last], labels[last]

    def boost(self, faces, labels, smoothness: float) -> tuple[np.ndarray, np.ndarray]:
        """(label (F,) int64, gain (F,) nats per unit area): the stroke label each face is nearest to (-1
        beyond every stroke's reach) and how much its data term is lowered; faces and labels checked and
        unique, as `refine` makes them. See the module docstring."""
        if self._surface is not None:
            faces, labels = self._inner._check(self._surface.stands_for[faces], labels)
            label, gain = self._inner.boost(faces, labels, smoothness)
            return label[self._surface.stands_for], gain[self._surface.stands_for]
        # strokes: connected groups of scribbled faces of one label
        scribbled = np.full(self.n_faces, -1, dtype=np.int64)
        scribbled[faces] = labels
        a, b = self._pairs[:, 0], self._pairs[:, 1]
        same = (scribbled[a] >= 0) & (scribbled[a] == scribbled[b])
        graph = scipy.sparse.coo_matrix((np.ones(same.sum()), (a[same], b[same])), shape=(self.n_faces,) * 2)
        group = scipy.sparse.csgraph.connected_components(graph, directed=False)[1][faces]
        group = np.unique(group, return_inverse=True)[1].reshape(-1)  # (S,) 0..G-1
        n_groups = int(group.max()) + 1
        excess = (self._unary[faces, labels] - self._unary[faces].min(axis=1)) / self._weight[faces]
        bias = np.array([np.quantile(excess[group == g], BIAS_QUANTILE) for g in range(n_groups)])
        # each face takes the nearest stroke (one multi-source search over every scribbled face)
        distance, _, source = scipy.sparse.csgraph.dijkstra(self._steps, directed=True, indices=faces, min_only=True,
                                                            limit=REACH * PART_LIMIT,
                                                            return_predecessors=True)
        found = source >= 0
        slot = np.full(self.n_faces, -1, dtype=np.int64)
        slot[faces] = np.arange(faces.size)
        nearest = group[slot[np.maximum(source, 0)]]  # (F,) the nearest stroke (where found)
        reach = np.where(found, np.clip((REACH - distance) / (REACH - CORE), 0.0, 1.0), 0.0)
        # the plain cut's connected part under each stroke
        part = self.parts(smoothness)
        under = np.zeros((n_groups, int(part.max()) + 1), dtype=bool)
        under[group, part[faces]] = True
        in_part = found & under[nearest, part]
        label = np.where((reach > 0) | in_part, labels[_first_of_group(group, n_groups)[nearest]], -1)
        gain = bias[nearest] * reach + MARGIN * np.maximum(reach, in_part)
        return label, np.where(label >= 0, gain, 0.0)

    def refine(self, faces, labels, smoothness) -> np.ndarray:
        """Labels (F,) int64 in 0..n_labels-1 under the strokes: ``faces`` (S,) int64 triangle indices,
        ``labels`` (S,) int64 their labels (a face given twice takes its last label). Every scribbled face
        has its label; with S == 0 this is the plain graph cut at ``smoothness`` (`plain`)."""
        smoothness = float(smoothness)
        if not np.isfinite(smoothness) or smoothness < 0:
            raise CorrectionError(f"smoothness must be finite and >= 0, got {smoothness}")
        faces, labels = self._check(faces, labels)
        if self._surface is not None:
            result = self._inner.refine(self._surface.stands_for[faces], labels, smoothness)[self._surface.stands_for]
            result[faces] = labels  # a scribbled face left out of the surface has its label too
            return result
        plain = self.plain(smoothness)
        if faces.size == 0:
            return plain.copy()
        label, gain = self.boost(faces, labels, smoothness)
        stroke_labels = np.unique(labels)
        window = label >= 0
        window[faces] = True
        nodes = np.flatnonzero(window)
        result = plain.copy()
        # the labels the window's cut may use: the strokes', the plain cut's, those in use there
        candidates = np.union1d(np.union1d(self._network_labels, stroke_labels), np.unique(plain[nodes]))
        column = np.full(self.n_labels, -1, dtype=np.int64)
        column[candidates] = np.arange(candidates.size)
        unary = self._unary[np.ix_(nodes, candidates)].copy()  # (W, K)
        boosted = label[nodes] >= 0
        rows = np.flatnonzero(boosted)
        unary[rows, column[label[nodes][rows]]] -= gain[nodes][rows] * self._weight[nodes][rows]
        # edges into the window from fixed faces: their cost enters the window face's data term
        local = np.full(self.n_faces, -1, dtype=np.int64)
        local[nodes] = np.arange(nodes.size)
        a, b = self._pairs[:, 0], self._pairs[:, 1]
        inside = window[a] & window[b]
        crossing = window[a] != window[b]
        inner, outer = np.where(window[a[crossing]], a[crossing], b[crossing]), np.where(
            window[a[crossing]], b[crossing], a[crossing])
        v = self._label_costs[np.ix_(candidates, np.arange(self.n_labels))]  # (K, n_labels)
        np.add.at(unary, local[inner], smoothness * self._costs[crossing][:, None] * v[:, plain[outer]].T)
        # hard constraints: at a scribbled face every other label costs more than any labelling's energy
        big = 2.0 * (np.abs(unary).max(axis=1).sum() + smoothness * self._costs[inside].sum() * v.max()) + 1.0
        rows = local[faces]
        unary[rows] = big
        unary[rows, column[labels]] = 0.0
        init = column[plain[nodes]]
        init[rows] = column[labels]
        if smoothness == 0:
            cut = unary.argmin(axis=1)
        else:
            cut, _ = graphcut.alpha_expansion(unary, local[np.c_[a[inside], b[inside]]], self._costs[inside],
                                              smoothness, init=init,
                                              label_costs=self._label_costs[np.ix_(candidates, candidates)])
        result[nodes] = candidates[cut]
        return result
