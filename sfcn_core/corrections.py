"""Corrections by strokes: one segmentation refined under scribbled faces that are hard constraints.

A stroke is a set of faces the user painted with one label. `Corrector.refine(faces, labels, smoothness)`
returns a labelling in which every scribbled face has its label and the stroke's label has spread to the
part the user means, up to the boundary they would draw, not just over the painted faces. It is the
graph cut of `sfcn_core.graphcut` (the same energy: data term from the probabilities, smoothness term over
the face adjacency) with two changes:

1. **Hard constraints.** At a scribbled face every other label costs ``BIG`` (finite, larger than any
   labelling's whole energy, so no move ever pays it: the expansion moves stay exact min-cuts).

2. **Spread.** For each stroke label k a distance ``d_k (F,)`` from its scribbled faces runs over the face
   adjacency graph (`scipy.sparse.csgraph.dijkstra`, stopped at ``REACH``), each step costing::

       w_pq = LENGTH_WEIGHT * |centroid_p - centroid_q| / sqrt(total area)
            + CREASE_WEIGHT * theta'_pq                       (normal angle; convex turns scaled down)
            + PROBABILITY_WEIGHT * |P_p - P_q|_1 / 2           (the network's probabilities)

   so the distance stays small inside a smooth region the network sees as one thing and grows across
   concave creases (where parts meet: the minima rule) and across the network's own boundaries (whose
   total variation along any path bounds the distance from below: a leak through a gap still pays the
   change of probabilities). Faces scribbled with another label are walls for d_k. The data term of k is
   then lowered by ``(bias_k + MARGIN) * clip((REACH - d_k) / (REACH - CORE), 0, 1)`` nats per unit area
   (the full correction up to CORE, none beyond REACH), where bias_k is
   what the stroke says about the network: how much worse k is than the best label on the stroke's faces
   (their `BIAS_QUANTILE`), i.e. how far the network was wrong there. Faces of the same part, with the
   same error, get about the same correction and flip; a crease or a change of the network's mind stops
   it, and the smoothness term puts the new boundary on the cheapest cut nearby (concave creases).

The cut runs only on the faces the spread reaches (plus the scribbled ones), the rest fixed at the plain
refinement at that smoothness (cached per smoothness): their edges into the window enter the window's data
term, so the window's cut is exact for the whole energy with the outside fixed. That keeps a stroke local
(faces far away in other parts do not change) and fast on big meshes.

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

__all__ = ["Corrector", "CorrectionError", "REACH", "CORE", "LENGTH_WEIGHT", "CREASE_WEIGHT", "PROBABILITY_WEIGHT",
           "CONVEX_CREASE", "MARGIN", "BIAS_QUANTILE"]

REACH = 1.0  # the distance at which a stroke's spread ends (the weights below are in these units)
CORE = 0.5  # up to this distance the stroke's label gets its full correction, then less, to none at REACH
LENGTH_WEIGHT = 1.0  # per sqrt(total area) of surface walked
CREASE_WEIGHT = 1.0  # per radian of concave normal turn (parts meet in valleys)
CONVEX_CREASE = 0.1  # the share of a convex turn (around a finger, over a ridge) that counts
PROBABILITY_WEIGHT = 2.0  # per unit of total-variation distance between probability rows
MARGIN = 1.0  # nats per unit area the stroke's label gains beyond the network's error at the stroke
BIAS_QUANTILE = 0.75  # of the stroke faces' error, as the correction to spread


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

    def __init__(self, mesh, probabilities, label_costs=None, n_labels=None):
        probabilities = np.asarray(probabilities, dtype=np.float64)
        if probabilities.ndim != 2 or probabilities.shape[0] != mesh.n_faces or probabilities.shape[1] < 1:
            raise CorrectionError(f"probabilities must be (F, L) with F = {mesh.n_faces}, "
                                  f"got shape {probabilities.shape}")
        n_network = probabilities.shape[1]
        n_labels = n_network if n_labels is None else int(n_labels)
        if n_labels < n_network:
            raise CorrectionError(f"n_labels must be >= {n_network} (the probabilities' labels), got {n_labels}")
        try:
            self._refiner = graphcut.Refiner(mesh, probabilities, label_costs=label_costs)
        except graphcut.GraphCutError as exc:
            raise CorrectionError(str(exc)) from None
        self.mesh = mesh
        self.n_labels = n_labels
        self.n_faces = int(mesh.n_faces)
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
        self._step = self._step_costs(mesh, probabilities)  # (A,)
        # the face graph as CSR, both directions, with the pair each entry comes from (data per label)
        a, b = self._pairs[:, 0], self._pairs[:, 1]
        rows, cols = np.r_[a, b], np.r_[b, a]
        entry_pair = np.r_[np.arange(a.size), np.arange(a.size)]
        order = np.lexsort((cols, rows))
        self._rows, self._cols, self._entry_pair = rows[order], cols[order], entry_pair[order]
        self._indptr = np.zeros(self.n_faces + 1, dtype=np.int64)
        np.cumsum(np.bincount(self._rows, minlength=self.n_faces), out=self._indptr[1:])
        self._plain: dict[float, np.ndarray] = {}

    @classmethod
    def from_segmentation(cls, segmentation, n_labels=None) -> Corrector:
        """The corrector of a `pipeline.Segmentation`: its prepared mesh, probabilities and label costs."""
        return cls(segmentation.prepared.mesh, segmentation.probabilities, segmentation.label_costs, n_labels)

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
        key = float(smoothness)
        if key not in self._plain:
            try:
                self._plain[key] = self._refiner.refine(key)
            except graphcut.GraphCutError as exc:
                raise CorrectionError(str(exc)) from None
        return self._plain[key]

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

    def spread(self, faces, labels) -> np.ndarray:
        """(F, n_labels) the reach in [0, 1] of each label's strokes on each face (1 at its scribbled faces,
        0 beyond ``REACH``); faces and labels as for `refine`, already checked and unique."""
        reach = np.zeros((self.n_faces, self.n_labels))
        scribbled = np.full(self.n_faces, -1, dtype=np.int64)
        scribbled[faces] = labels
        for k in np.unique(labels):
            wall = (scribbled >= 0) & (scribbled != k)
            data = self._step[self._entry_pair]
            data = np.where(wall[self._rows] | wall[self._cols], np.inf, data)
            graph = scipy.sparse.csr_matrix((data, self._cols, self._indptr), shape=(self.n_faces,) * 2)
            distance = scipy.sparse.csgraph.dijkstra(graph, directed=True, indices=faces[labels == k],
                                                     min_only=True, limit=REACH)
            reach[:, k] = np.clip((REACH - distance) / (REACH - CORE), 0.0, 1.0)
        return reach

    def refine(self, faces, labels, smoothness) -> np.ndarray:
        """Labels (F,) int64 in 0..n_labels-1 under the strokes: ``faces`` (S,) int64 triangle indices,
        ``labels`` (S,) int64 their labels (a face given twice takes its last label). Every scribbled face
        has its label; with S == 0 this is the plain graph cut at ``smoothness`` (`plain`)."""
        smoothness = float(smoothness)
        if not np.isfinite(smoothness) or smoothness < 0:
            raise CorrectionError(f"smoothness must be finite and >= 0, got {smoothness}")
        faces, labels = self._check(faces, labels)
        plain = self.plain(smoothness)
        if faces.size == 0:
            return plain.copy()
        reach = self.spread(faces, labels)
        stroke_labels = np.unique(labels)
        window = reach.max(axis=1) > 0
        window[faces] = True
        nodes = np.flatnonzero(window)
        result = plain.copy()
        # the labels the window's cut may use: the strokes', the plain cut's, those in use there
        candidates = np.union1d(np.union1d(self._network_labels, stroke_labels), np.unique(plain[nodes]))
        column = np.full(self.n_labels, -1, dtype=np.int64)
        column[candidates] = np.arange(candidates.size)
        unary = self._unary[np.ix_(nodes, candidates)].copy()  # (W, K)
        weight = self._weight[nodes]
        for k in stroke_labels:
            on_stroke = faces[labels == k]
            excess = (self._unary[on_stroke, k] - self._unary[on_stroke].min(axis=1)) / self._weight[on_stroke]
            bias = float(np.quantile(excess, BIAS_QUANTILE)) + MARGIN
            unary[:, column[k]] -= bias * reach[nodes, k] * weight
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
