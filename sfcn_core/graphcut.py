"""Multi-label graph-cut refinement of per-face label probabilities (thesis section 5).

The refined labelling ``l (F,)`` minimises a Potts energy over the face-adjacency graph::

    E(l) = sum_p U[p, l_p]  +  smoothness * sum_(p,q) c_pq [l_p != l_q]

or, with label costs V (L, L) (`label_costs_from_adjacency`: a pair of labels never seen meeting in the
training shapes costs up to 2x; expansion only), ``smoothness * sum_(p,q) c_pq V[l_p, l_q]``.

Data term (per face p, label k)::

    U[p, k] = -log(max(prob[p, k], PROBABILITY_FLOOR)) * area_p / unit_area

``PROBABILITY_FLOOR = 1e-6`` bounds the cost of a label the network rules out at 13.8 nats, so a face can
still be overruled by a strong boundary argument and a zero probability never gives an infinite capacity.
The data term is weighted by face area (degenerate faces get a floor of 1e-3 of the mean area, so that the
arg-max stays the unique minimum at smoothness 0): with a plain per-face sum a region's data term would
grow with its face count, i.e. 4x under one subdivision, while its boundary length stays the same, and one
smoothness value would mean different things on a 3k and a 50k-face mesh.

Smoothness term (per adjacency pair, `smoothness_costs`)::

    c_pq = -log((theta'_pq / pi + ANGLE_EPS) / (1 + ANGLE_EPS)) * e_pq / unit_length
    theta'_pq = theta_pq * (CONVEX_SCALE if the crease is convex else 1)

with ``theta_pq = Mesh.face_adjacency_angle`` the angle between the two normals (0 on a flat surface, pi on
a knife edge) and ``e_pq`` the shared edge's length. Cutting a flat region costs ``-log(eps / (1 + eps))``
(4.6 nats per unit length for eps = 0.01), cutting a sharp concave crease almost nothing; convex creases are
made dearer than concave ones of the same angle (parts meet in valleys: the minima rule used by Shapira et
al. and Kalogerakis et al. 2010). ``c_pq >= 0`` and the Potts form ``c_pq [l_p != l_q]`` is a metric on the
labels, so both alpha-beta swap and alpha-expansion moves are exact binary min-cuts.

Why not the thesis's formula: section 5 writes ``-log(theta_uv / pi) e_uv`` with ``theta_uv`` "the
dihedral angle in degrees". The dihedral angle is pi on a flat surface, so that cost is lowest (``-log(180
/ pi) < 0``, negative, not a valid cut weight) where the surface is flat and highest at creases: the wrong
way round, and in degrees it is negative almost everywhere. The reference code also scaled the whole
smoothness term by 0.001 against the data term, which makes the refinement a near no-op, consistent with
the thesis's "< 0.1 point" result. Here theta is the normal angle (0 = flat), in radians, and the weight is
chosen by cross-validation (bench/bench_graphcut.py, BENCHMARKS.md).

Units, so that ``smoothness`` means the same at any resolution: lengths are measured in
``unit_length = sqrt(total_area / REFERENCE_FACES)`` and areas in ``unit_area = total_area /
REFERENCE_FACES`` (REFERENCE_FACES = 10,000). Both terms are then independent of the triangulation (a
region's data term is its area, a boundary's cost its length) and of the mesh's scale; on a 10,000-face
mesh of even triangles one face weighs about 1 and one edge about 1.5. Cleaning a round blob of radius r
(in unit lengths) whose data terms are worse by dD nats per unit area pays off when smoothness * c * 2 pi
r < pi r^2 dD, i.e. smoothness sets the size of the smallest island that survives, the same on every mesh.
The total area is that of the whole mesh, all components together: an object made of several pieces (a
chair whose legs are separate shells) is smoothed as one object, not each piece at its own scale.

Labels considered: a label is left out of the moves when its probability is below ``SKIP_PROBABILITY``
(1e-3) on every face (a label that is the arg-max somewhere is always kept). Such a label starts on no
face, would cost at least -log(1e-3) = 6.9 nats per unit area wherever it went, against at most log(L) for
the arg-max of a normalised row, with no neighbour of that label to save boundary against: a move to it
cannot lower the energy in practice, and skipping it saves one expansion or L-1 swap moves per sweep.

Defaults (bench/bench_graphcut.py, BENCHMARKS.md "Graph cut"): smoothness 3, chosen by cross-validation
on PSB shapes with synthetic noisy predictions (the best value moves with the noise level; re-choose it
with `choose_smoothness` on a network's predictions, as a model's ``graphcut`` metadata records).
Alpha-expansion is the default method: on those shapes it reached the same accuracy as swap, a lower
energy more often than not, in less time; swap is kept as the thesis's algorithm (figure 26).

Entry points: `smoothness_costs`, `unary_costs`, `label_costs` (from a model's label adjacency, the one
place the label costs are built; `adjacent_label_ids` finds that adjacency on a labelled shape),
`label_costs_from_adjacency`, `energy`, `alpha_beta_swap` (figure 26),
`alpha_expansion`, `keep_found_labels`, `Refiner` (precomputes once; ``.refine(smoothness)`` for the viewer's
slider: the cut, then `keep_found_labels`), `refine`,
`choose_smoothness` (cross-validation over labelled shapes).
"""
from __future__ import annotations

import time

import numpy as np

from .errors import Cancelled, SFCNError
from .repair import surface_of

PROBABILITY_FLOOR = 1e-6
ANGLE_EPS = 0.01
CONVEX_SCALE = 0.5
REFERENCE_FACES = 10_000
SKIP_PROBABILITY = 1e-3
DEFAULT_SMOOTHNESS = 3.0  # chosen by cross-validation on noisy PSB predictions (BENCHMARKS.md)
DEFAULT_METHOD = "expansion"  # as good as swap, a little faster on PSB (BENCHMARKS.md)
METHODS = ("swap", "expansion")
MAX_SWEEPS = 100
_RELATIVE_TOLERANCE = 1e-12  # a move must lower the energy by more than rounding


class GraphCutError(SFCNError, ValueError):
    """The one error of this module: inputs of the wrong shape or with invalid values."""


# -- energy terms ------------------------------------------------------------------------------
def _units(mesh) -> tuple[float, float]:
    total = float(mesh.total_area)
    if not np.isfinite(total) or total <= 0:
        raise GraphCutError(f"{mesh.path or '<array mesh>'}: the mesh has zero area; cannot weigh a graph cut")
    unit_area = total / REFERENCE_FACES
    return unit_area, float(np.sqrt(unit_area))


def smoothness_costs(mesh, angle_eps: float = ANGLE_EPS, convex_scale: float = CONVEX_SCALE,
                     units_of=None) -> np.ndarray:
    """Cost of cutting each face-adjacency pair: (A,) float64, >= 0, aligned with ``mesh.face_adjacency``.

    ``c = -log((theta' / pi + angle_eps) / (1 + angle_eps)) * edge_length / unit_length`` with theta' the
    normal angle, scaled by ``convex_scale`` on convex creases (so convex creases cost more to cut than
    concave ones); see the module docstring for the units, which are those of the mesh ``units_of`` (by
    default ``mesh`` itself; a part of a mesh cut on its own passes the whole, `sfcn_core.band`)."""
    if not angle_eps > 0:
        raise GraphCutError(f"angle_eps must be > 0, got {angle_eps}")
    if not 0 <= convex_scale <= 1:
        raise GraphCutError(f"convex_scale must be in [0, 1], got {convex_scale}")
    _, unit_length = _units(mesh if units_of is None else units_of)
    theta = np.asarray(mesh.face_adjacency_angle, dtype=np.float64)
    theta = np.where(mesh.face_adjacency_convex, theta * convex_scale, theta)
    angle_cost = -np.log((theta / np.pi + angle_eps) / (1.0 + angle_eps))
    return np.maximum(angle_cost, 0.0) * (mesh.face_adjacency_edge_length / unit_length)


def unary_costs(mesh, probabilities, units_of=None) -> np.ndarray:
    """Data term U (F, L) float64 from probabilities (F, L): ``-log(max(p, 1e-6)) * area / unit_area``,
    in the units (and with the degenerate-face floor) of the mesh ``units_of`` (default ``mesh``)."""
    probabilities = _check_probabilities(probabilities, mesh.n_faces)
    reference = mesh if units_of is None else units_of
    unit_area, _ = _units(reference)
    areas = mesh.face_areas
    weight = np.maximum(areas, 1e-3 * reference.face_areas.mean()) / unit_area
    return -np.log(np.maximum(probabilities, PROBABILITY_FLOOR)) * weight[:, None]


def energy(unary, pairs, costs, smoothness: float, labels, label_costs=None) -> float:
    """E(labels) for unary (F, L), pairs (A, 2), costs (A,), labels (F,) and label_costs (L, L) (None:
    Potts)."""
    unary, pairs, costs = _check_problem(unary, pairs, costs)
    labels = _check_labels(labels, unary.shape)
    return _energy(unary, pairs, costs * float(smoothness), labels, _check_label_costs(label_costs, unary.shape[1]))


def _energy(unary, pairs, weights, labels, label_costs=None) -> float:
    data = unary[np.arange(unary.shape[0]), labels].sum()
    la, lb = labels[pairs[:, 0]], labels[pairs[:, 1]]
    if label_costs is None:
        return float(data + weights[la != lb].sum())
    return float(data + (weights * label_costs[la, lb]).sum())


def label_costs_from_adjacency(adjacent, unseen_cost: float) -> np.ndarray:
    """Label costs (L, L) for `alpha_expansion`: 0 on the diagonal, 1 for a pair of labels that ``adjacent``
    (L, L) bool marks as meeting somewhere in the training shapes, ``unseen_cost`` (in [1, 2], so the costs
    stay a metric) for a pair that never does."""
    adjacent = np.asarray(adjacent, dtype=bool)
    if adjacent.ndim != 2 or adjacent.shape[0] != adjacent.shape[1]:
        raise GraphCutError(f"adjacent must be (L, L), got shape {adjacent.shape}")
    if not 1.0 <= float(unseen_cost) <= 2.0:
        raise GraphCutError(f"the cost of an unseen label pair must be in [1, 2] (a metric), got {unseen_cost}")
    costs = np.where(adjacent | adjacent.T, 1.0, float(unseen_cost))
    np.fill_diagonal(costs, 0.0)
    return costs


def label_costs(pairs, label_ids, unseen_cost: float) -> np.ndarray:
    """Label costs (L, L) over the L model label ids ``label_ids`` (a category's, in its order) from
    ``pairs``, the [i, j] model label ids that meet on the training shapes (a model's ``label_adjacency``,
    as `adjacent_label_ids` finds them): `label_costs_from_adjacency` of the pairs among those labels
    (pairs with a label outside them are ignored). The one place label costs are built."""
    position = {int(gid): k for k, gid in enumerate(label_ids)}
    adjacent = np.zeros((len(position), len(position)), dtype=bool)
    for i, j in pairs:  # a few dozen pairs from the metadata
        if i in position and j in position:
            adjacent[position[i], position[j]] = True
    return label_costs_from_adjacency(adjacent, unseen_cost)


def adjacent_label_ids(mesh, labels, category: str, index: dict[str, int]) -> set[tuple[int, int]]:
    """{(i, j)}, i < j: the model label ids (``index``: name -> id, names "<category>/<label>") of the label
    pairs that meet on a labelled mesh of ``category`` (`labels.adjacent_label_names`); what `sfcn train`
    records as ``label_adjacency`` for `label_costs`."""
    from .labels import adjacent_label_names

    ids = [(index.get(f"{category}/{x}"), index.get(f"{category}/{y}")) for x, y in adjacent_label_names(mesh, labels)]
    return {tuple(sorted(p)) for p in ids if None not in p}


# -- validation --------------------------------------------------------------------------------
def _check_probabilities(probabilities, n_faces: int) -> np.ndarray:
    probabilities = np.asarray(probabilities, dtype=np.float64)
    if probabilities.ndim != 2 or probabilities.shape[0] != n_faces or probabilities.shape[1] < 1:
        raise GraphCutError(f"probabilities must be (F, L) with F = {n_faces}, got shape {probabilities.shape}")
    if not np.all(np.isfinite(probabilities)) or probabilities.min() < 0:
        raise GraphCutError("probabilities must be finite and non-negative")
    return probabilities


def _check_problem(unary, pairs, costs):
    unary = np.asarray(unary, dtype=np.float64)
    if unary.ndim != 2 or unary.shape[1] < 1:
        raise GraphCutError(f"unary must be (F, L), got shape {unary.shape}")
    if not np.all(np.isfinite(unary)):
        raise GraphCutError("unary costs must be finite")
    pairs = np.asarray(pairs)
    if pairs.size == 0:
        pairs = pairs.reshape(0, 2).astype(np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer):
        raise GraphCutError(f"pairs must be (A, 2) integers, got shape {pairs.shape}")
    pairs = pairs.astype(np.int64)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= unary.shape[0]):
        raise GraphCutError(f"pairs must index faces 0..{unary.shape[0] - 1}")
    costs = np.asarray(costs, dtype=np.float64)
    if costs.shape != (pairs.shape[0],):
        raise GraphCutError(f"costs must be (A,) with A = {pairs.shape[0]}, got shape {costs.shape}")
    if not np.all(np.isfinite(costs)) or (costs.size and costs.min() < 0):
        raise GraphCutError("costs must be finite and non-negative")
    return unary, pairs, costs


def _check_label_costs(label_costs, n_labels: int) -> np.ndarray | None:
    """None (Potts) or (L, L) costs: symmetric, 0 on the diagonal, > 0 off it, and a metric (the triangle
    inequality), which makes every expansion move a submodular binary cut."""
    if label_costs is None:
        return None
    v = np.asarray(label_costs, dtype=np.float64)
    if v.shape != (n_labels, n_labels):
        raise GraphCutError(f"label costs must be ({n_labels}, {n_labels}), got shape {v.shape}")
    off = ~np.eye(n_labels, dtype=bool)
    if not np.all(np.isfinite(v)) or np.any(np.diag(v) != 0) or np.any(v[off] <= 0) or not np.allclose(v, v.T):
        raise GraphCutError("label costs must be finite and symmetric, 0 on the diagonal and positive off it")
    if np.any(v[:, None, :] > v[:, :, None] + v[None, :, :] + 1e-9):  # v[a, c] <= v[a, b] + v[b, c]
        raise GraphCutError("label costs must satisfy the triangle inequality (a metric) for alpha-expansion")
    return v


def _check_labels(labels, unary_shape) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.shape != (unary_shape[0],) or not np.issubdtype(labels.dtype, np.integer):
        raise GraphCutError(f"labels must be (F,) integers with F = {unary_shape[0]}, got shape {labels.shape}")
    if labels.size and (labels.min() < 0 or labels.max() >= unary_shape[1]):
        raise GraphCutError(f"labels must be in 0..{unary_shape[1] - 1}")
    return labels.astype(np.int64)


def _start(unary, pairs, costs, smoothness, init, labels):
    unary, pairs, costs = _check_problem(unary, pairs, costs)
    smoothness = float(smoothness)
    if not np.isfinite(smoothness) or smoothness < 0:
        raise GraphCutError(f"smoothness must be finite and >= 0, got {smoothness}")
    current = unary.argmin(axis=1) if init is None else _check_labels(init, unary.shape).copy()
    if labels is None:
        candidates = np.arange(unary.shape[1])
    else:
        candidates = np.unique(np.asarray(labels, dtype=np.int64))
        if candidates.size and (candidates.min() < 0 or candidates.max() >= unary.shape[1]):
            raise GraphCutError(f"labels to consider must be in 0..{unary.shape[1] - 1}")
        candidates = np.union1d(candidates, np.unique(current))  # the labels in use are always movable
    return unary, pairs, costs * smoothness, current, candidates


# -- moves -------------------------------------------------------------------------------------
def _min_cut(n_nodes, sink_cost_minus_source_cost, edge_i, edge_j, edge_w):
    """Binary labelling x (n,) bool minimising sum_i d_i x_i + sum_e w_e [x_i != x_j] (w >= 0)."""
    import maxflow  # imported here: only the cut needs it

    graph = maxflow.Graph[float](n_nodes, edge_i.size)
    ids = np.asarray(graph.add_nodes(n_nodes))
    d = sink_cost_minus_source_cost
    # a node on the sink side cuts its source edge: the source capacity is the cost of x = 1
    graph.add_grid_tedges(ids, np.maximum(d, 0.0), np.maximum(-d, 0.0))
    if edge_i.size:
        graph.add_edges(edge_i, edge_j, edge_w, edge_w)
    graph.maxflow()
    return graph.get_grid_segments(ids)


def _check_cancel(cancel) -> None:
    if cancel is not None and cancel():
        raise Cancelled("cancelled")


def alpha_beta_swap(unary, pairs, costs, smoothness: float, init=None, labels=None, max_sweeps: int = MAX_SWEEPS,
                    cancel=None):
    """Alpha-beta swap (Boykov, Veksler & Zabih 2001; thesis figure 26) for the Potts energy.

    Args:
        unary: (F, L) data costs.  pairs: (A, 2) face pairs.  costs: (A,) cut costs, >= 0.
        smoothness: lambda >= 0, multiplies ``costs``.
        init: (F,) starting labelling; the arg-min of ``unary`` when None.
        labels: label ids the moves may use (the labels of ``init`` are always included); all when None.
        cancel: ``cancel() -> bool``, checked before each move; True raises `errors.Cancelled`.
    Returns:
        labels (F,) int64, a swap-local minimum (no single alpha-beta swap lowers E) unless max_sweeps ran
        out; energies: list of E after each sweep, the first entry being E(init), non-increasing.

    Each move (alpha, beta) cuts only the faces labelled alpha or beta: for the Potts model the edges to
    faces outside the pair cost the same whichever of the two labels a face takes, so they drop out. For
    the same reason a move that found nothing is not retried until a face of alpha or beta has changed.
    """
    unary, pairs, weights, current, candidates = _start(unary, pairs, costs, smoothness, init, labels)
    energies = [_energy(unary, pairs, weights, current)]
    n_faces, n_labels = unary.shape
    # each face's neighbours as a CSR of directed pairs, so a move touches only its own faces' edges
    src, dst, wt = np.r_[pairs[:, 0], pairs[:, 1]], np.r_[pairs[:, 1], pairs[:, 0]], np.r_[weights, weights]
    order = np.argsort(src, kind="stable")
    src, dst, wt = src[order], dst[order], wt[order]
    indptr = np.zeros(n_faces + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n_faces), out=indptr[1:])
    by_label = np.argsort(current, kind="stable")
    bounds = np.searchsorted(current[by_label], np.arange(n_labels + 1))
    members = [by_label[bounds[k]:bounds[k + 1]] for k in range(n_labels)]  # faces of each label
    local = np.empty(n_faces, dtype=np.int64)
    in_pair = np.zeros(n_faces, dtype=bool)
    version = np.zeros(n_labels, dtype=np.int64)  # bumped whenever a label's faces change
    tried: dict[tuple[int, int], tuple[int, int]] = {}  # pair -> label versions when its move was optimal
    for _ in range(max_sweeps):
        improved = False
        for i, alpha in enumerate(candidates):
            for beta in candidates[i + 1:]:
                key = (int(alpha), int(beta))
                if members[alpha].size + members[beta].size == 0 or tried.get(key) == (version[alpha], version[beta]):
                    continue
                _check_cancel(cancel)
                tried[key] = (version[alpha], version[beta])
                nodes = np.concatenate([members[alpha], members[beta]])
                old = np.zeros(nodes.size, dtype=bool)
                old[members[alpha].size:] = True
                local[nodes] = np.arange(nodes.size)
                in_pair[nodes] = True
                counts = indptr[nodes + 1] - indptr[nodes]
                first = np.cumsum(counts) - counts
                half = np.repeat(indptr[nodes] - first, counts) + np.arange(counts.sum())
                half = half[in_pair[dst[half]] & (src[half] < dst[half])]  # each pair inside once
                in_pair[nodes] = False
                ea, eb, ew = local[src[half]], local[dst[half]], wt[half]
                d = unary[nodes, beta] - unary[nodes, alpha]
                is_beta = _min_cut(nodes.size, d, ea, eb, ew)
                if np.array_equal(is_beta, old):
                    continue
                old_e = d[old].sum() + ew[old[ea] != old[eb]].sum()
                new_e = d[is_beta].sum() + ew[is_beta[ea] != is_beta[eb]].sum()
                if new_e < old_e - _RELATIVE_TOLERANCE * (abs(energies[-1]) + 1.0):
                    current[nodes] = np.where(is_beta, beta, alpha)
                    members[alpha], members[beta] = nodes[~is_beta], nodes[is_beta]
                    version[alpha] += 1
                    version[beta] += 1
                    tried[key] = (version[alpha], version[beta])  # the pair is now at its swap optimum
                    improved = True
        energies.append(_energy(unary, pairs, weights, current))
        if not improved:
            energies.pop()  # a sweep with no move repeats the last energy
            break
    return current, energies


def alpha_expansion(unary, pairs, costs, smoothness: float, init=None, labels=None, max_sweeps: int = MAX_SWEEPS,
                    label_costs=None, cancel=None):
    """Alpha-expansion (Boykov, Veksler & Zabih 2001); the arguments (``cancel`` too) and returns of
    `alpha_beta_swap`, and
    ``label_costs`` (L, L): the pairwise term becomes ``smoothness * c_pq * label_costs[l_p, l_q]``, a
    metric (`label_costs_from_adjacency`); None is Potts (1 off the diagonal). The result is an
    expansion-local minimum (within a factor 2 of the optimum for Potts). Each move lets every face not
    labelled alpha keep its label or take alpha; for a metric the binary problem is submodular: for two
    such faces p, q with w = smoothness * c_pq and V = label_costs, E00 = E(keep, keep) = w V[l_p, l_q],
    E01 = E(keep, alpha) = w V[l_p, alpha], E10 = w V[alpha, l_q], E11 = 0, which is (E10 - E01 - E00)/2
    on p, (E01 - E10 - E00)/2 on q and (E01 + E10 - E00)/2 >= 0 on the edge."""
    unary, pairs, weights, current, candidates = _start(unary, pairs, costs, smoothness, init, labels)
    v = _check_label_costs(label_costs, unary.shape[1])
    if v is None:
        v = 1.0 - np.eye(unary.shape[1])
    energies = [_energy(unary, pairs, weights, current, v)]
    a, b = pairs[:, 0], pairs[:, 1]
    n = unary.shape[0]
    local = np.empty(n, dtype=np.int64)
    stale = set()  # labels whose expansion found nothing since the last change
    for _ in range(max_sweeps):
        improved = False
        for alpha in candidates:
            if alpha in stale:
                continue
            _check_cancel(cancel)
            movable = current != alpha
            nodes = np.flatnonzero(movable)
            if nodes.size == 0:
                stale.add(alpha)
                continue
            local[nodes] = np.arange(nodes.size)
            d = unary[nodes, alpha] - unary[nodes, current[nodes]]
            both = movable[a] & movable[b]
            ea, eb, ew = a[both], b[both], weights[both]
            e00 = ew * v[current[ea], current[eb]]
            e01 = ew * v[current[ea], alpha]
            e10 = ew * v[alpha, current[eb]]
            np.add.at(d, local[ea], 0.5 * (e10 - e01 - e00))
            np.add.at(d, local[eb], 0.5 * (e01 - e10 - e00))
            one = movable[a] != movable[b]  # the other face is alpha already
            lone = np.where(movable[a[one]], a[one], b[one])
            np.add.at(d, local[lone], -weights[one] * v[current[lone], alpha])
            to_alpha = _min_cut(nodes.size, d, local[ea], local[eb], 0.5 * (e01 + e10 - e00))
            if not to_alpha.any():
                stale.add(alpha)
                continue
            proposal = current.copy()
            proposal[nodes[to_alpha]] = alpha
            new_e = _energy(unary, pairs, weights, proposal, v)
            old_e = _energy(unary, pairs, weights, current, v)
            if new_e < old_e - _RELATIVE_TOLERANCE * (abs(old_e) + 1.0):
                current = proposal
                stale = {alpha}
                improved = True
            else:
                stale.add(alpha)
        energies.append(_energy(unary, pairs, weights, current, v))
        if not improved:
            energies.pop()
            break
    return current, energies


_SOLVERS = {"swap": alpha_beta_swap, "expansion": alpha_expansion}


# -- the refinement used by the pipeline and the viewer ----------------------------------------
class Refiner:
    """Precomputed graph cut for one mesh and one prediction; ``refine(smoothness)`` re-runs only the cut
    (and gives back a label it took from every face, `keep_found_labels`).

    Args:
        mesh: the `Mesh`.  probabilities: (F, L) per-face label probabilities (rows need not sum to 1).
        method: "swap" or "expansion".  angle_eps, convex_scale: see `smoothness_costs`.
        label_costs: (L, L) metric label costs (`label_costs_from_adjacency`), expansion only; None: Potts.
    Attributes:
        predicted: (F,) int64 arg-max labelling.  considered: label ids the moves use (see SKIP_PROBABILITY).
        energies: the energy history of the last `refine`'s cut (before `keep_found_labels`).  seconds: its wall
            time.
    """

    def __init__(self, mesh, probabilities, method: str = DEFAULT_METHOD, angle_eps: float = ANGLE_EPS,
                 convex_scale: float = CONVEX_SCALE, label_costs=None):
        if method not in METHODS:
            raise GraphCutError(f"method must be one of {METHODS}, got {method!r}")
        probabilities = _check_probabilities(probabilities, mesh.n_faces)
        label_costs = _check_label_costs(label_costs, probabilities.shape[1])
        if label_costs is not None and method != "expansion":
            raise GraphCutError("label costs need method 'expansion' (the swap moves here are Potts only)")
        self.method = method
        self.n_labels = probabilities.shape[1]
        self.predicted = probabilities.argmax(axis=1).astype(np.int64)
        keep = probabilities.max(axis=0) >= SKIP_PROBABILITY
        keep[self.predicted] = True
        self.considered = np.flatnonzero(keep)
        # the cut runs on the mesh's surface (`repair.surface_of`): across its T-junction cracks, and without
        # repeated triangles (whose twins, folded flat onto each other, it would cut apart for nothing) or
        # debris; each surface triangle has its input triangle's probabilities, and each input triangle the
        # label of the surface triangle it stands for
        found = surface_of(mesh)
        surface, parent = found.mesh, found.parent
        self._stands_for = None if surface is mesh else found.stands_for
        on_surface = probabilities if surface is mesh else probabilities[parent]
        self._unary = unary_costs(surface, on_surface[:, self.considered])
        self._pairs = np.asarray(surface.face_adjacency, dtype=np.int64).reshape(-1, 2)
        self._costs = smoothness_costs(surface, angle_eps, convex_scale)
        to_column = np.full(self.n_labels, -1, dtype=np.int64)
        to_column[self.considered] = np.arange(self.considered.size)
        self._start = to_column[self.predicted if surface is mesh else self.predicted[parent]]
        self._label_costs = None if label_costs is None else label_costs[np.ix_(self.considered, self.considered)]
        self._last = self._start
        self.energies: list[float] = []
        self.seconds = 0.0

    @property
    def n_faces(self) -> int:
        return int(self.predicted.size)

    def refine(self, smoothness: float, warm_start: bool = False, cancel=None) -> np.ndarray:
        """Refined labels (F,) int64 in the probabilities' label ids. Starts from the arg-max, so one
        smoothness always gives one answer; ``warm_start=True`` starts from the previous result instead
        (a slider's next value is usually close), which may settle in a different local minimum.
        ``cancel() -> bool`` is checked before each move: True raises `errors.Cancelled` and the previous
        result stays the warm start."""
        started = time.perf_counter()
        if float(smoothness) == 0.0:
            self._last, self.energies = self._start, []
        else:
            init = self._last if warm_start else self._start
            extra = {} if self._label_costs is None else {"label_costs": self._label_costs}
            cut, self.energies = _SOLVERS[self.method](self._unary, self._pairs, self._costs, smoothness, init,
                                                       cancel=cancel, **extra)
            self._last = keep_found_labels(self._unary, self._pairs, self._start, cut)
        self.seconds = time.perf_counter() - started
        labels = self.considered[self._last]
        return labels if self._stands_for is None else labels[self._stands_for]


def keep_found_labels(unary, pairs, start, labels) -> np.ndarray:
    """``labels`` (F,) of a cut with every label of the arg-max ``start`` (F,) that the cut took from every
    face given back on one of its parts: of the connected regions (through ``pairs`` (A, 2)) where ``start``
    has that label, the one whose data term (``unary`` (F, L)) falls the most by taking it back, where it
    falls at all.

    Why: the smoothness term weighs a cut by its dihedral angle, so a boundary across smooth surface is dear,
    and a thin part between two others whose boundaries lie there (the bridge of a pair of glasses between
    its lenses, PSB's "middle") costs two such boundaries; the cut saves both by giving the part to its
    neighbours, however sure the network was, and two parts of one label become one. A label the network
    found survives the cut this way, nowhere else does the cut change; parameter-free (BENCHMARKS.md,
    "Labels the cut took away")."""
    vanished = np.setdiff1d(np.unique(start), np.unique(labels))
    if vanished.size == 0:
        return labels
    from .partition import regions

    part = regions(pairs, start)  # the start's connected regions of one label
    out = labels.copy()
    for label in vanished:
        faces = np.flatnonzero(start == label)
        gain = unary[faces, labels[faces]] - unary[faces, label]  # the data term saved by taking it back
        _, at = np.unique(part[faces], return_inverse=True)
        per_part = np.bincount(at, weights=gain)
        best = int(np.argmax(per_part))
        if per_part[best] > 0:
            out[faces[at == best]] = label
    return out


def refine(mesh, probabilities, smoothness: float = DEFAULT_SMOOTHNESS, method: str = DEFAULT_METHOD) -> np.ndarray:
    """Refined labels (F,) int64 for probabilities (F, L) on ``mesh``; smoothness 0 gives the arg-max."""
    return Refiner(mesh, probabilities, method=method).refine(smoothness)


def choose_smoothness(meshes, probabilities, labels, grid, method: str = DEFAULT_METHOD,
                      convex_scale: float = CONVEX_SCALE):
    """Pick the smoothness in ``grid`` with the best mean area-weighted accuracy over labelled shapes.

    Args:
        meshes: list of `Mesh`.  probabilities: list of (F_i, L) arrays.  labels: list of (F_i,) truth.
        grid: smoothness values to try (0 = the arg-max, included for reference when listed).
        method, convex_scale: as for `Refiner`.
    Returns:
        (best smoothness, accuracy (S, G) per shape and grid value). Ties go to the first in ``grid``.
    """
    from .metrics import area_accuracy

    if not (len(meshes) == len(probabilities) == len(labels)) or not meshes:
        raise GraphCutError("meshes, probabilities and labels must be non-empty lists of the same length")
    grid = np.asarray(grid, dtype=np.float64)
    accuracy = np.zeros((len(meshes), grid.size))
    for i, (mesh, prob, truth) in enumerate(zip(meshes, probabilities, labels)):
        refiner = Refiner(mesh, prob, method=method, convex_scale=convex_scale)
        for j, value in enumerate(grid):
            accuracy[i, j] = area_accuracy(mesh, refiner.refine(value), truth)
    mean = accuracy.mean(axis=0)
    return float(grid[int(np.flatnonzero(mean >= mean.max() - 1e-12)[0])]), accuracy
