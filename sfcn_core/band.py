"""The graph cut of a big mesh: cut the work mesh, carry its labels back, re-cut a band at full resolution.

The network's probabilities of a simplified mesh are constant over each work triangle (`prepare.to_work`),
so on a big mesh the full-resolution cut (`graphcut.Refiner`) spends nearly all its time on faces whose
label is never in doubt. `band_cut` instead

1. cuts the work mesh (F_work triangles) with the work-level probabilities (each work triangle's
   area-weighted mean of the input triangles mapped to it; uniform for a work triangle none maps to),
2. carries those labels to every input triangle through ``to_work``,
3. marks the band: the input triangles whose work triangle lies within ``rings`` work-mesh rings of a label
   boundary of step 1 (a width in work triangles, so the same share of the surface at any input
   resolution), and
4. re-runs the cut (alpha-expansion, the same energy, units of the whole mesh: `graphcut.unary_costs` and
   `graphcut.smoothness_costs` with ``units_of``) on the band's triangles only, each triangle outside the
   band fixed at its carried label: an edge from a band triangle p to a fixed neighbour q of label l_q
   becomes the unary term ``smoothness * c_pq * V[k, l_q]`` on p (V the label costs, Potts when None).
   Each connected piece of the band moves only among its own labels (those it starts with, its fixed
   ring's and its arg-max labels); a piece of two labels is one exact binary cut (an alpha-beta swap),
   where expansion would alternate two moves. One sweep of moves (`BAND_SWEEPS`).

The band and its fixed ring are found through shared vertices (no face adjacency of the whole mesh is
built); only the band and that ring form a small mesh whose face adjacency gives the pairs. Everything
is deterministic. `pipeline.segment` takes this path for meshes of `BAND_MIN_FACES` triangles or more
that were simplified; agreement with the full cut and the accuracy of both against ground truth are in
BENCHMARKS.md ("Big meshes", bench/bench_band.py).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from . import graphcut
from .mesh import Mesh
from .repair import surface_of

# from here (simplified meshes) `pipeline.segment` cuts by band_cut: every PSB mesh keeps the full cut, and
# from about this size the full cut costs several times the band cut (BENCHMARKS.md, "Big meshes")
BAND_MIN_FACES = 100_000
BAND_RINGS = 2  # work-mesh rings either side of a coarse label boundary: chosen by measurement (BENCHMARKS.md)
# sweeps of moves over a band: it starts from the work mesh's converged cut, and later sweeps mostly confirm
# the first (the same labels on all but a thousandth of the area, measured: BENCHMARKS.md, "Big meshes")
BAND_SWEEPS = 1


@dataclass(eq=False)
class BandCut:
    """What `band_cut` found for a mesh of F triangles.

    labels: (F,) int64 the final labels (probability column ids); carried: (F,) int64 the work mesh's cut
    carried to every triangle; band: (F,) bool the triangles re-cut at full resolution (outside it
    labels == carried); seconds: {"coarse", "band", "cut"}."""

    labels: np.ndarray
    carried: np.ndarray
    band: np.ndarray
    seconds: dict = field(default_factory=dict)


def work_probabilities(probabilities: np.ndarray, to_work: np.ndarray, areas: np.ndarray,
                       n_work: int) -> np.ndarray:
    """(F_work, L) float64: each work triangle's area-weighted mean of the probabilities (F, L) of the input
    triangles that ``to_work`` (F,) maps to it; uniform 1/L for a work triangle none maps to."""
    n_labels = probabilities.shape[1]
    weight = np.maximum(areas, 1e-12 * max(float(areas.mean()), 1e-300))  # degenerate triangles still count
    total = np.bincount(to_work, weights=weight, minlength=n_work)
    out = np.stack([np.bincount(to_work, weights=weight * probabilities[:, k], minlength=n_work)
                    for k in range(n_labels)], axis=1)
    mapped = total > 0
    out[mapped] /= total[mapped, None]
    out[~mapped] = 1.0 / n_labels
    return out


def band_mask(work_mesh: Mesh, work_labels: np.ndarray, to_work: np.ndarray, rings: int = BAND_RINGS) -> np.ndarray:
    """(F,) bool: the input triangles whose work triangle (``to_work`` (F,)) is on a label boundary of
    ``work_labels`` (F_work,) or within ``rings`` face-adjacency rings of one on ``work_mesh``."""
    pairs = work_mesh.face_adjacency
    differ = work_labels[pairs[:, 0]] != work_labels[pairs[:, 1]]
    near = np.zeros(work_mesh.n_faces, dtype=bool)
    near[pairs[differ].reshape(-1)] = True
    adjacency = work_mesh.face_adjacency_matrix
    for _ in range(int(rings)):
        near |= (adjacency @ near.astype(np.float64)) > 0
    return near[to_work]


def band_cut(mesh: Mesh, work_mesh: Mesh, to_work: np.ndarray, probabilities: np.ndarray, smoothness: float,
             label_costs: np.ndarray | None = None, rings: int = BAND_RINGS, cancel=None) -> BandCut:
    """The graph cut of ``mesh`` (F triangles) through its ``work_mesh`` (module doc).

    Args:
        mesh: the mesh the labels are for (the prepared, oriented one: the cut reads convex creases).
        work_mesh, to_work: its work mesh and (F,) map (`prepare.PreparedMesh`).
        probabilities: (F, L) per-triangle label probabilities.  smoothness: the cut's weight, >= 0.
        label_costs: (L, L) metric label costs, or None (Potts).  rings: the band's half width in work
        triangles.  cancel: ``cancel() -> bool``, checked before every move (True raises `errors.Cancelled`).
    Returns:
        a `BandCut`; its labels are the arg-max where ``smoothness`` is 0."""
    probabilities = np.asarray(probabilities)
    if probabilities.ndim != 2 or probabilities.shape[0] != mesh.n_faces:
        raise graphcut.GraphCutError(f"probabilities must be (F, L) with F = {mesh.n_faces}, "
                                     f"got shape {probabilities.shape}")
    to_work = np.asarray(to_work, dtype=np.int64)
    if to_work.shape != (mesh.n_faces,) or (to_work.size and (to_work.min() < 0 or to_work.max() >= work_mesh.n_faces)):
        raise graphcut.GraphCutError(f"to_work must be ({mesh.n_faces},) work triangle ids")
    seconds = {}
    t0 = time.perf_counter()
    predicted = probabilities.argmax(axis=1).astype(np.int64)
    if float(smoothness) == 0.0:
        none = np.zeros(mesh.n_faces, dtype=bool)
        return BandCut(labels=predicted, carried=predicted, band=none, seconds={"coarse": 0.0, "band": 0.0, "cut": 0.0})
    surface = surface_of(mesh)
    if surface.mesh is not mesh:  # cut on the surface, as `graphcut.Refiner` cuts (its comment says why)
        on_surface = band_cut(surface.mesh, work_mesh, to_work[surface.parent], probabilities[surface.parent],
                              smoothness, label_costs, rings, cancel)
        at = surface.stands_for
        return BandCut(labels=on_surface.labels[at], carried=on_surface.carried[at], band=on_surface.band[at],
                       seconds=on_surface.seconds)
    coarse = graphcut.Refiner(work_mesh, work_probabilities(probabilities, to_work, mesh.face_areas, work_mesh.n_faces),
                              label_costs=label_costs).refine(smoothness, cancel=cancel)
    carried = coarse[to_work]
    seconds["coarse"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    band = band_mask(work_mesh, coarse, to_work, rings)
    labels = carried.copy()
    if not band.any():
        seconds.update(band=time.perf_counter() - t0, cut=0.0)
        return BandCut(labels=_found_labels_kept(mesh, probabilities, predicted, labels), carried=carried, band=band,
                       seconds=seconds)
    # the band's fixed ring: triangles outside it that share a vertex with it (every edge neighbour is one)
    in_band_vertex = np.zeros(mesh.n_vertices, dtype=bool)
    in_band_vertex[mesh.faces[band].reshape(-1)] = True
    ring = ~band & in_band_vertex[mesh.faces].any(axis=1)
    band_ids, ring_ids = np.flatnonzero(band), np.flatnonzero(ring)
    local = Mesh(vertices=mesh.vertices, faces=mesh.faces[np.r_[band_ids, ring_ids]],
                 source_face=np.zeros(band_ids.size + ring_ids.size, dtype=np.int64), n_source_faces=1, path=mesh.path)
    pairs = local.face_adjacency  # (A_local, 2), a < b: band triangles are 0..n_band-1
    costs = graphcut.smoothness_costs(local, units_of=mesh)
    n_band = band_ids.size
    inside = pairs[:, 1] < n_band
    crossing = (pairs[:, 0] < n_band) & ~inside  # a < b: the band triangle is the first
    seconds["band"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    n_labels = probabilities.shape[1]
    v = np.ones((n_labels, n_labels)) - np.eye(n_labels) if label_costs is None else np.asarray(label_costs, float)
    # the ring's rows are computed and dropped: one call, the whole mesh's units and area floor
    unary = graphcut.unary_costs(local, probabilities[np.r_[band_ids, ring_ids]], units_of=mesh)[:n_band]
    fixed_label = labels[ring_ids[pairs[crossing, 1] - n_band]]
    np.add.at(unary, pairs[crossing, 0], float(smoothness) * costs[crossing, None] * v[fixed_label])
    # Each connected piece of the band (usually the seam between two parts) has its moves limited to the
    # labels that take part there: those it starts with, those of its fixed ring and its faces' arg-max
    # labels. Any other label is the arg-max nowhere near and borders nothing, so an expansion to it cannot
    # pay (as graphcut.SKIP_PROBABILITY's labels), and the whole band's moves would try every label on every
    # band face. Pieces with the same labels are cut together: they share no edge, so a min cut over all of
    # them is each one's own.
    band_pairs, band_costs = pairs[inside], costs[inside]
    n_pieces, piece = scipy.sparse.csgraph.connected_components(
        scipy.sparse.coo_matrix((np.ones(band_pairs.shape[0]), (band_pairs[:, 0], band_pairs[:, 1])),
                                shape=(n_band, n_band)), directed=False)
    present = np.zeros((n_pieces, n_labels), dtype=bool)
    present[piece, carried[band_ids]] = True
    present[piece, predicted[band_ids]] = True
    present[piece[pairs[crossing, 0]], fixed_label] = True
    label_sets, set_of_piece = np.unique(present, axis=0, return_inverse=True)  # (S, L): a few distinct sets
    group = set_of_piece.reshape(-1)[piece]  # (n_band,) each band triangle's label set
    n_groups = label_sets.shape[0]
    by_group = np.argsort(group, kind="stable")
    bounds = np.searchsorted(group[by_group], np.arange(n_groups + 1))
    pair_group = group[band_pairs[:, 0]]
    pair_order = np.argsort(pair_group, kind="stable")
    pair_bounds = np.searchsorted(pair_group[pair_order], np.arange(n_groups + 1))
    local_id = np.empty(n_band, dtype=np.int64)
    local_id[by_group] = np.arange(n_band) - np.repeat(bounds[:-1], np.diff(bounds))
    extra = {} if label_costs is None else {"label_costs": v}
    start = carried[band_ids]
    cut = start.copy()
    for k in range(n_groups):  # one vectorised cut per set of labels
        if label_sets[k].sum() < 2:
            continue  # one label all round: nothing to move
        faces_k = by_group[bounds[k]:bounds[k + 1]]
        pairs_k = pair_order[pair_bounds[k]:pair_bounds[k + 1]]
        labels_k = np.flatnonzero(label_sets[k])
        if labels_k.size == 2:
            # two labels: one binary min cut is the exact optimum (a swap of the pair, its edges weighted by
            # the pair's label cost), where expansion would alternate the two moves
            a, b = labels_k
            cut[faces_k], _ = graphcut.alpha_beta_swap(unary[faces_k], local_id[band_pairs[pairs_k]],
                                                       band_costs[pairs_k] * v[a, b], float(smoothness),
                                                       init=start[faces_k], labels=labels_k, max_sweeps=BAND_SWEEPS,
                                                       cancel=cancel)
            continue
        cut[faces_k], _ = graphcut.alpha_expansion(unary[faces_k], local_id[band_pairs[pairs_k]], band_costs[pairs_k],
                                                   float(smoothness), init=start[faces_k], labels=labels_k,
                                                   max_sweeps=BAND_SWEEPS, cancel=cancel, **extra)
    labels[band_ids] = cut
    labels = _found_labels_kept(mesh, probabilities, predicted, labels)
    seconds["cut"] = time.perf_counter() - t0
    return BandCut(labels=labels, carried=carried, band=band, seconds=seconds)


def _found_labels_kept(mesh, probabilities, predicted, labels):
    """``labels`` with `graphcut.keep_found_labels` over the whole mesh, as the full-resolution cut gives
    them: the band's re-cut may take away again a thin part the work mesh's cut kept. The (F, L) data term
    is made only when some arg-max label is gone."""
    if np.setdiff1d(np.unique(predicted), np.unique(labels)).size == 0:
        return labels
    return graphcut.keep_found_labels(graphcut.unary_costs(mesh, probabilities), mesh.face_adjacency, predicted, labels)
