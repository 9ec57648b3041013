"""Graph-cut refinement: exactness on tiny graphs (brute force), local optimality, energy history, repair of a
noisy labelling of a real mesh, resolution independence, odd inputs."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse.csgraph

from sfcn_core import graphcut
from sfcn_core.labels import read_labels
from sfcn_core.mesh import from_arrays
from sfcn_core.metrics import area_accuracy
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")
SOLVERS = {"swap": graphcut.alpha_beta_swap, "expansion": graphcut.alpha_expansion}


# -- helpers -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def human():
    mesh = load_mesh(SAMPLES / "human_9.off")
    truth = read_labels(SAMPLES / "human_9_labels.txt", mesh).labels
    assert (truth >= 0).all() and truth.max() == 7
    return mesh, truth


def noisy_probabilities(mesh, truth, n_labels, seed, n_patches=12, rings=4, face_noise=1.2):
    """Ground truth with random patches (a few face rings around random seeds) flipped to another label,
    plus independent per-face noise on the logits."""
    rng = np.random.default_rng(seed)
    logits = 4.0 * np.eye(n_labels)[truth]
    seeds = rng.choice(mesh.n_faces, size=n_patches, replace=False)
    ring = scipy.sparse.csgraph.dijkstra(mesh.face_adjacency_matrix, indices=seeds, unweighted=True, limit=rings)
    for j, dist in enumerate(ring):
        flip = np.isfinite(dist)
        logits[flip] = 4.0 * np.eye(n_labels)[(truth[seeds[j]] + 1 + j % (n_labels - 1)) % n_labels]
    logits += face_noise * rng.normal(size=logits.shape)
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


def random_problem(rng, n_nodes, n_labels, density=0.4):
    pairs = np.array([(i, j) for i in range(n_nodes) for j in range(i + 1, n_nodes) if rng.random() < density],
                     dtype=np.int64).reshape(-1, 2)
    unary = rng.exponential(1.0, size=(n_nodes, n_labels))
    costs = rng.exponential(1.0, size=pairs.shape[0])
    return unary, pairs, costs


def all_energies(unary, pairs, costs, smoothness, labellings, label_costs=None):
    """Energies (N,) of labellings (N, F), vectorised: the brute-force reference (Potts, or label costs)."""
    data = unary[np.arange(unary.shape[0])[None, :], labellings].sum(axis=1)
    la, lb = labellings[:, pairs[:, 0]], labellings[:, pairs[:, 1]]
    pair_cost = (la != lb) if label_costs is None else label_costs[la, lb]
    return data + smoothness * (pair_cost * costs[None, :]).sum(axis=1)


def brute_force_minimum(unary, pairs, costs, smoothness, label_costs=None):
    f, n_labels = unary.shape
    labellings = np.asarray(list(itertools.product(range(n_labels), repeat=f)), dtype=np.int64)
    energies = all_energies(unary, pairs, costs, smoothness, labellings, label_costs)
    return float(energies.min())


def best_swap(unary, pairs, costs, smoothness, labels, alpha, beta):
    """The lowest energy reachable from ``labels`` by one alpha-beta swap, by enumeration."""
    nodes = np.flatnonzero((labels == alpha) | (labels == beta))
    choices = np.asarray(list(itertools.product((alpha, beta), repeat=nodes.size)), dtype=np.int64)
    labellings = np.repeat(labels[None, :], choices.shape[0], axis=0)
    labellings[:, nodes] = choices
    return float(all_energies(unary, pairs, costs, smoothness, labellings).min())


def best_expansion(unary, pairs, costs, smoothness, labels, alpha, label_costs=None):
    nodes = np.flatnonzero(labels != alpha)
    take = np.asarray(list(itertools.product((False, True), repeat=nodes.size)), dtype=bool).reshape(
        2 ** nodes.size, nodes.size)
    labellings = np.repeat(labels[None, :], take.shape[0], axis=0)
    labellings[:, nodes] = np.where(take, alpha, labels[nodes][None, :])
    return float(all_energies(unary, pairs, costs, smoothness, labellings, label_costs).min())


def subdivide(mesh):
    """Midpoint subdivision: each triangle into 4 coplanar children; returns (mesh, parent (4F,))."""
    faces = mesh.faces
    sides = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    edges, side_edge = np.unique(sides, axis=0, return_inverse=True)
    mid = mesh.n_vertices + side_edge.reshape(-1, 3)  # midpoint vertex of sides ab, bc, ca
    vertices = np.vstack([mesh.vertices, 0.5 * (mesh.vertices[edges[:, 0]] + mesh.vertices[edges[:, 1]])])
    a, b, c = faces.T
    ab, bc, ca = mid.T
    children = np.stack([np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))], axis=1)
    parent = np.repeat(np.arange(mesh.n_faces), 4)
    return from_arrays(vertices, children.reshape(-1, 3)), parent


# -- exactness and local optimality on tiny graphs ---------------------------------------------
@pytest.mark.parametrize("method", sorted(SOLVERS))
def test_two_labels_is_the_exact_minimum(method):
    rng = np.random.default_rng(1)
    for trial in range(40):
        n_nodes = int(rng.integers(2, 13))
        unary, pairs, costs = random_problem(rng, n_nodes, 2)
        smoothness = float(rng.choice([0.3, 1.0, 3.0]))
        labels, energies = SOLVERS[method](unary, pairs, costs, smoothness)
        best = brute_force_minimum(unary, pairs, costs, smoothness)
        assert energies[-1] == pytest.approx(best, abs=1e-9), f"trial {trial}"
        assert graphcut.energy(unary, pairs, costs, smoothness, labels) == pytest.approx(energies[-1], abs=1e-12)


def test_swap_result_is_swap_local_minimum_and_near_optimal():
    rng = np.random.default_rng(2)
    excess = []
    for trial in range(30):
        n_labels = int(rng.integers(3, 5))
        n_nodes = 8 if n_labels == 3 else 7
        unary, pairs, costs = random_problem(rng, n_nodes, n_labels)
        smoothness = float(rng.choice([0.5, 1.0, 2.0]))
        init = rng.integers(0, n_labels, size=n_nodes)
        labels, energies = graphcut.alpha_beta_swap(unary, pairs, costs, smoothness, init=init)
        final = energies[-1]
        for alpha, beta in itertools.combinations(range(n_labels), 2):
            reachable = best_swap(unary, pairs, costs, smoothness, labels, alpha, beta)
            assert reachable >= final - 1e-9, f"trial {trial}: swap {alpha}-{beta} lowers E to {reachable} < {final}"
        optimum = brute_force_minimum(unary, pairs, costs, smoothness)
        assert final >= optimum - 1e-9
        excess.append(final / optimum - 1.0)
    excess = np.asarray(excess)
    # a swap-local minimum need not be global, but on these small problems it nearly always is
    assert (excess < 1e-9).mean() >= 0.7, excess
    assert excess.max() < 0.5, excess


def test_expansion_result_is_expansion_local_minimum_within_factor_two():
    rng = np.random.default_rng(3)
    for _ in range(30):
        n_labels = int(rng.integers(3, 5))
        n_nodes = 8 if n_labels == 3 else 7
        unary, pairs, costs = random_problem(rng, n_nodes, n_labels)
        smoothness = float(rng.choice([0.5, 1.0, 2.0]))
        labels, energies = graphcut.alpha_expansion(unary, pairs, costs, smoothness)
        for alpha in range(n_labels):
            assert best_expansion(unary, pairs, costs, smoothness, labels, alpha) >= energies[-1] - 1e-9
        optimum = brute_force_minimum(unary, pairs, costs, smoothness)
        assert optimum - 1e-9 <= energies[-1] <= 2.0 * optimum + 1e-9  # Boykov et al.'s bound for Potts


def test_expansion_with_label_costs_is_an_expansion_local_minimum():
    """A metric label cost (a pair of labels never seen meeting costs up to 2x): every move is still an
    exact binary cut, so no single expansion lowers the energy, by enumeration."""
    rng = np.random.default_rng(11)
    for _ in range(30):
        n_labels = int(rng.integers(3, 5))
        unary, pairs, costs = random_problem(rng, 8 if n_labels == 3 else 7, n_labels)
        adjacent = rng.random((n_labels, n_labels)) < 0.5
        label_costs = graphcut.label_costs_from_adjacency(adjacent, float(rng.choice([1.5, 2.0])))
        smoothness = float(rng.choice([0.5, 1.0, 2.0]))
        labels, energies = graphcut.alpha_expansion(unary, pairs, costs, smoothness, label_costs=label_costs)
        assert np.all(np.diff(energies) <= 1e-9)
        assert energies[-1] == pytest.approx(graphcut.energy(unary, pairs, costs, smoothness, labels, label_costs))
        for alpha in range(n_labels):
            assert best_expansion(unary, pairs, costs, smoothness, labels, alpha, label_costs) >= energies[-1] - 1e-9
        optimum = brute_force_minimum(unary, pairs, costs, smoothness, label_costs)
        assert optimum - 1e-9 <= energies[-1] <= 4.0 * optimum + 1e-9  # 2 max(V) / min(V) (Boykov et al.)
    # Potts written out as label costs is Potts
    unary, pairs, costs = random_problem(rng, 30, 4)
    potts = graphcut.alpha_expansion(unary, pairs, costs, 1.0)
    spelled = graphcut.alpha_expansion(unary, pairs, costs, 1.0, label_costs=1.0 - np.eye(4))
    np.testing.assert_array_equal(potts[0], spelled[0])
    assert potts[1] == spelled[1]


def test_label_costs_from_a_models_label_adjacency(human):
    """From the pairs `sfcn train` records (model label ids) on the real labels of a PSB Human, over a
    category's label ids in its order: the pairs that meet cost 1, the others 1.5."""
    mesh, _ = human
    truth = read_labels(SAMPLES / "human_9_labels.txt", mesh)
    index = {f"Human/{name}": 10 + k for k, name in enumerate(truth.names)}  # model ids of another layout
    pairs = graphcut.adjacent_label_ids(mesh, truth, "Human", index)
    a, b = mesh.face_adjacency.T
    met = {tuple(sorted((10 + int(x), 10 + int(y)))) for x, y in zip(truth.labels[a], truth.labels[b]) if x != y}
    assert pairs == met and len(pairs) >= 3
    ids = sorted(index.values())[::-1] + [99]  # reversed, and a label no shape has
    costs = graphcut.label_costs(sorted(pairs) + [[1, 2]], ids, 1.5)  # the pair [1, 2] has no label here
    for i, gi in enumerate(ids):
        for j, gj in enumerate(ids):
            assert costs[i, j] == (0 if i == j else 1.0 if tuple(sorted((gi, gj))) in met else 1.5)


def test_label_costs_from_adjacency_and_what_is_refused(human):
    mesh, truth = human
    adjacent = np.zeros((3, 3), dtype=bool)
    adjacent[0, 1] = True  # one-sided: the pair meets either way round
    costs = graphcut.label_costs_from_adjacency(adjacent, 2.0)
    np.testing.assert_array_equal(costs, [[0, 1, 2], [1, 0, 2], [2, 2, 0]])
    with pytest.raises(graphcut.GraphCutError, match=r"\[1, 2\]"):
        graphcut.label_costs_from_adjacency(adjacent, 3.0)  # past 2 the costs are no metric
    p = np.full((mesh.n_faces, 3), 1 / 3)
    for bad, message in ((np.array([[0, 1, 3], [1, 0, 1], [3, 1, 0]]), "triangle"),
                         (np.array([[0, 1, 1], [2, 0, 1], [1, 1, 0]]), "symmetric"),
                         (np.ones((3, 3)), "diagonal"), (np.zeros((2, 2)), r"\(3, 3\)")):
        with pytest.raises(graphcut.GraphCutError, match=message):
            graphcut.Refiner(mesh, p, label_costs=bad)
    with pytest.raises(graphcut.GraphCutError, match="expansion"):
        graphcut.Refiner(mesh, p, method="swap", label_costs=costs)


def test_an_island_of_a_label_never_seen_beside_its_surroundings_goes_first(human):
    """A patch where label 2 is mildly preferred, inside a region of label 0: when 0 and 2 never met on the
    training shapes, the boundary around the patch costs twice as much, so the cut removes the patch at a
    smoothness where Potts keeps it, and never keeps more of it than Potts does. (Label 2 is also sure on
    a patch at the feet, so it never leaves the mesh and `keep_found_labels` has nothing to give back.)"""
    mesh, truth = human
    seed = int(np.argmax(mesh.face_centroids[:, 1]))  # the top of the head
    ring = scipy.sparse.csgraph.dijkstra(mesh.face_adjacency_matrix, indices=[seed], unweighted=True, limit=8)[0]
    island = np.isfinite(ring)
    foot = int(np.argmin(mesh.face_centroids[:, 1]))
    sure = np.isfinite(scipy.sparse.csgraph.dijkstra(mesh.face_adjacency_matrix, indices=[foot], unweighted=True,
                                                     limit=8)[0])
    p = np.where(island[:, None], [0.35, 0.15, 0.5], np.where(sure[:, None], [0.05, 0.05, 0.9], [0.6, 0.3, 0.1]))
    adjacent = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)
    refiners = (graphcut.Refiner(mesh, p),
                graphcut.Refiner(mesh, p, label_costs=graphcut.label_costs_from_adjacency(adjacent, 2.0)))
    area = mesh.face_areas
    kept = np.array([[area[(r.refine(s) == 2) & island].sum() for r in refiners] for s in (0.25, 0.5, 1.0, 2.0, 4.0)])
    assert kept[0, 0] > 0 and np.all(kept[:, 1] <= kept[:, 0] + 1e-12), kept
    assert np.any((kept[:, 1] == 0) & (kept[:, 0] > 0)), kept


@pytest.mark.parametrize("method", sorted(SOLVERS))
def test_energy_never_increases_and_history_matches(human, method):
    mesh, truth = human
    probabilities = noisy_probabilities(mesh, truth, 8, seed=4)
    unary = graphcut.unary_costs(mesh, probabilities)
    costs = graphcut.smoothness_costs(mesh)
    init = np.random.default_rng(5).integers(0, 8, size=mesh.n_faces)  # a bad start: many sweeps
    labels, energies = SOLVERS[method](unary, mesh.face_adjacency, costs, 2.0, init=init)
    assert len(energies) >= 3
    assert np.all(np.diff(energies) <= 1e-9 * abs(energies[0]))
    assert energies[-1] < 0.5 * energies[0]
    assert graphcut.energy(unary, mesh.face_adjacency, costs, 2.0, labels) == pytest.approx(energies[-1], rel=1e-12)
    # converged: running again from the result finds nothing
    again, more = SOLVERS[method](unary, mesh.face_adjacency, costs, 2.0, init=labels)
    assert np.array_equal(again, labels) and len(more) == 1


@pytest.mark.parametrize("method", graphcut.METHODS)
def test_cancel_is_checked_between_moves_and_leaves_the_refiner_as_it_was(human, method):
    """A cancel() that turns True at its k-th call raises Cancelled at that call (it is asked before every
    move, not once per run); the next refine gives what a fresh Refiner gives."""
    from sfcn_core.errors import Cancelled

    mesh, truth = human
    probabilities = noisy_probabilities(mesh, truth, 8, seed=7)
    calls = []

    def count():
        calls.append(1)
        return False

    refiner = graphcut.Refiner(mesh, probabilities, method=method)
    expected = refiner.refine(2.0, cancel=count)
    n_moves = len(calls)
    assert n_moves > 3  # several moves, each asked
    for k in (1, n_moves // 2):
        asked = []

        def cancel_at_k(k=k, asked=asked):
            asked.append(1)
            return len(asked) >= k

        with pytest.raises(Cancelled):
            refiner.refine(2.0, cancel=cancel_at_k)
        assert len(asked) == k
    np.testing.assert_array_equal(refiner.refine(2.0, warm_start=True), expected)  # the warm start is kept
    np.testing.assert_array_equal(graphcut.Refiner(mesh, probabilities, method=method).refine(2.0), expected)


# -- the refinement on real meshes -------------------------------------------------------------
@pytest.mark.parametrize("method", graphcut.METHODS)
def test_noisy_labelling_of_a_real_mesh_is_repaired(human, method):
    mesh, truth = human
    probabilities = noisy_probabilities(mesh, truth, 8, seed=6)
    before = area_accuracy(mesh, probabilities.argmax(axis=1), truth)
    refined = graphcut.Refiner(mesh, probabilities, method=method).refine(graphcut.DEFAULT_SMOOTHNESS)
    after = area_accuracy(mesh, refined, truth)
    assert before < 0.9, before  # the corruption is real
    assert after > 0.96, (before, after)


def test_smoothness_zero_returns_the_arg_max(human):
    mesh, truth = human
    probabilities = noisy_probabilities(mesh, truth, 8, seed=7)
    argmax = probabilities.argmax(axis=1)
    refiner = graphcut.Refiner(mesh, probabilities)
    assert not np.array_equal(refiner.refine(3.0), argmax)
    assert np.array_equal(refiner.refine(0.0), argmax)
    assert np.array_equal(graphcut.refine(mesh, probabilities, smoothness=0.0), argmax)
    # and the solvers themselves reach it from any start when nothing couples the faces
    unary = graphcut.unary_costs(mesh, probabilities)
    init = np.random.default_rng(8).integers(0, 8, size=mesh.n_faces)
    for solver in SOLVERS.values():
        labels, _ = solver(unary, mesh.face_adjacency, graphcut.smoothness_costs(mesh), 0.0, init=init)
        assert np.array_equal(labels, argmax)


def test_larger_smoothness_gives_shorter_boundaries(human):
    mesh, truth = human
    probabilities = noisy_probabilities(mesh, truth, 8, seed=9)
    refiner = graphcut.Refiner(mesh, probabilities)
    a, b = mesh.face_adjacency.T
    lengths = []
    for smoothness in (0.0, 0.5, 2.0, 8.0):
        labels = refiner.refine(smoothness)
        lengths.append(mesh.face_adjacency_edge_length[labels[a] != labels[b]].sum())
    assert np.all(np.diff(lengths) < 0), lengths


def test_subdivided_mesh_gives_the_same_energy_and_labelling(human):
    mesh, truth = human
    fine, parent = subdivide(mesh)
    assert fine.n_faces == 4 * mesh.n_faces
    probabilities = noisy_probabilities(mesh, truth, 8, seed=10)
    coarse_refiner = graphcut.Refiner(mesh, probabilities)
    fine_refiner = graphcut.Refiner(fine, probabilities[parent])
    # the energy of a labelling and of its copy on the subdivided mesh are equal (area and length units)
    some = coarse_refiner.refine(1.0)
    e_coarse = graphcut.energy(graphcut.unary_costs(mesh, probabilities), mesh.face_adjacency,
                               graphcut.smoothness_costs(mesh), 1.0, some)
    e_fine = graphcut.energy(graphcut.unary_costs(fine, probabilities[parent]), fine.face_adjacency,
                             graphcut.smoothness_costs(fine), 1.0, some[parent])
    assert e_fine == pytest.approx(e_coarse, rel=1e-6)
    for smoothness in (1.0, graphcut.DEFAULT_SMOOTHNESS, 6.0):
        coarse = coarse_refiner.refine(smoothness)
        refined_fine = fine_refiner.refine(smoothness)
        area = fine.face_areas
        agree = area[refined_fine == coarse[parent]].sum() / area.sum()
        assert agree > 0.97, (smoothness, agree)
        changed = area[refined_fine != probabilities[parent].argmax(axis=1)].sum() / area.sum()
        assert changed > 0.05  # the cut did real work in both


def test_scale_does_not_change_costs(human):
    mesh, _ = human
    scaled = from_arrays(mesh.vertices * 37.0, mesh.faces)
    assert np.allclose(graphcut.smoothness_costs(scaled), graphcut.smoothness_costs(mesh), rtol=1e-9)
    p = np.full((mesh.n_faces, 3), 1 / 3)
    assert np.allclose(graphcut.unary_costs(scaled, p), graphcut.unary_costs(mesh, p), rtol=1e-9)


def test_costs_are_dear_on_flat_surfaces_and_cheap_on_concave_creases(human):
    mesh, _ = human
    costs = graphcut.smoothness_costs(mesh)
    _, unit_length = graphcut._units(mesh)
    per_length = costs / (mesh.face_adjacency_edge_length / unit_length)
    theta = mesh.face_adjacency_angle
    convex = mesh.face_adjacency_convex
    assert costs.min() >= 0
    flat = -np.log(graphcut.ANGLE_EPS / (1 + graphcut.ANGLE_EPS))
    assert per_length[theta < 1e-6].size == 0 or np.allclose(per_length[theta < 1e-6], flat)
    assert per_length.max() <= flat + 1e-12
    for mask in (convex, ~convex):  # decreasing in the angle on each kind of crease
        order = np.argsort(theta[mask])
        assert np.all(np.diff(per_length[mask][order]) <= 1e-12)
    # at the same angle, concave creases are cheaper to cut than convex ones
    sharp = theta > 0.5
    assert per_length[sharp & ~convex].mean() < per_length[sharp & convex].mean()


# -- odd inputs ---------------------------------------------------------------------------------
@pytest.mark.parametrize("method", graphcut.METHODS)
def test_components_isolated_faces_and_absent_labels(human, method):
    mesh, truth = human
    n = mesh.n_vertices
    # big enough to be a part of its own, not a speck of debris (`repair.surface_of`), which would take the
    # label of the surface nearest it (tests/test_surface.py)
    lone = np.array([[0.0, 0.0, 5.0], [0.1, 0.0, 5.0], [0.0, 0.1, 5.0]])
    vertices = np.vstack([mesh.vertices, mesh.vertices + [3.0, 0.0, 0.0], lone])
    faces = np.vstack([mesh.faces, mesh.faces + n, [[2 * n, 2 * n + 1, 2 * n + 2]]])
    twice = from_arrays(vertices, faces)
    assert twice.n_components == 3
    p = noisy_probabilities(mesh, truth, 8, seed=11)
    q = noisy_probabilities(mesh, truth, 8, seed=12)
    lone_p = np.array([[0.1, 0.2, 0.3, 0.05, 0.05, 0.1, 0.1, 0.1]])
    probabilities = np.vstack([p, q, lone_p])
    # two extra labels: one that nothing predicts (all zero), one below SKIP_PROBABILITY everywhere
    padded = np.hstack([probabilities, np.zeros((twice.n_faces, 1)), np.full((twice.n_faces, 1), 1e-5)])
    refiner = graphcut.Refiner(twice, padded, method=method)
    assert list(refiner.considered) == list(range(8))
    labels = refiner.refine(graphcut.DEFAULT_SMOOTHNESS)
    assert labels.max() < 8
    assert labels[-1] == 2  # the isolated face keeps its arg-max
    f = mesh.n_faces
    # each component is repaired as when refined alone, at the smoothness that means the same there: the
    # units come from the whole mesh's area, so E scales by unit_area and lambda by sqrt(area ratio)
    same = graphcut.DEFAULT_SMOOTHNESS * np.sqrt(twice.total_area / mesh.total_area)
    alone_p, alone_q = graphcut.refine(mesh, p, same, method), graphcut.refine(mesh, q, same, method)
    assert not np.array_equal(alone_p, p.argmax(axis=1))
    assert np.array_equal(labels[:f], alone_p)
    assert np.array_equal(labels[f:2 * f], alone_q)
    # skipping the two labels changes nothing: the full solver with every label gives the same result
    full, _ = SOLVERS[method](graphcut.unary_costs(twice, padded), twice.face_adjacency,
                              graphcut.smoothness_costs(twice), graphcut.DEFAULT_SMOOTHNESS, init=padded.argmax(axis=1))
    assert np.array_equal(full, labels)


@pytest.mark.parametrize("method", graphcut.METHODS)
def test_a_label_absent_from_the_arg_max_can_still_win(human, method):
    mesh, _ = human
    # faces are at random 0.5 / 0.45 / 0.05 or 0.05 / 0.45 / 0.5: label 1 is nowhere the arg-max, but with
    # strong smoothing one label everywhere is best, and label 1 costs least everywhere at once
    first = np.random.default_rng(14).random(mesh.n_faces) < 0.5
    p = np.where(first[:, None], [0.5, 0.45, 0.05], [0.05, 0.45, 0.5])
    refiner = graphcut.Refiner(mesh, p, method=method)
    assert 1 not in refiner.predicted
    unary, costs = graphcut.unary_costs(mesh, p), graphcut.smoothness_costs(mesh)
    cut, _ = SOLVERS[method](unary, mesh.face_adjacency, costs, 20.0)
    assert np.array_equal(cut, np.ones(mesh.n_faces))
    # the refiner gives each label the cut took from every face one of its arg-max regions back
    refined = refiner.refine(20.0)
    assert np.array_equal(refined, graphcut.keep_found_labels(unary, mesh.face_adjacency, refiner.predicted, cut))
    assert set(np.unique(refined)) == {0, 1, 2} and (refined == 1).mean() > 0.9


def test_warm_start_is_a_valid_descent(human):
    mesh, truth = human
    refiner = graphcut.Refiner(mesh, noisy_probabilities(mesh, truth, 8, seed=13))
    cold = refiner.refine(2.0)
    refiner.refine(1.5)
    warm = refiner.refine(2.0, warm_start=True)
    assert np.all(np.diff(refiner.energies) <= 0)
    assert area_accuracy(mesh, warm, cold) > 0.97


def test_bad_shapes_raise_graph_cut_error(human):
    mesh, _ = human
    with pytest.raises(graphcut.GraphCutError, match=r"\(F, L\) with F = 5274"):
        graphcut.Refiner(mesh, np.ones((10, 3)))
    with pytest.raises(graphcut.GraphCutError, match="finite"):
        graphcut.Refiner(mesh, np.full((mesh.n_faces, 3), np.nan))
    unary = np.ones((4, 2))
    with pytest.raises(graphcut.GraphCutError, match=r"\(A,\) with A = 1"):
        graphcut.alpha_beta_swap(unary, [[0, 1]], [1.0, 2.0], 1.0)
    with pytest.raises(graphcut.GraphCutError, match=r"\(A, 2\)"):
        graphcut.alpha_beta_swap(unary, [[0, 1, 2]], [1.0], 1.0)
    with pytest.raises(graphcut.GraphCutError, match="non-negative"):
        graphcut.alpha_expansion(unary, [[0, 1]], [-1.0], 1.0)
    with pytest.raises(graphcut.GraphCutError, match="smoothness"):
        graphcut.alpha_beta_swap(unary, [[0, 1]], [1.0], -1.0)
    with pytest.raises(graphcut.GraphCutError, match=r"\(F,\) integers with F = 4"):
        graphcut.alpha_beta_swap(unary, [[0, 1]], [1.0], 1.0, init=[0, 1])
    with pytest.raises(graphcut.GraphCutError, match="method"):
        graphcut.Refiner(mesh, np.ones((mesh.n_faces, 2)), method="icm")


def test_a_thin_part_the_cut_takes_away_comes_back_and_nothing_else_moves():
    """Eight squares in a flat row (every boundary across smooth surface is dear): lens, lens, bridge, lens,
    lens... where the network prefers the bridge on squares 4-5 (0.6 against 0.4). A strong cut gives the
    bridge to the lenses, both its boundaries saved; the refiner gives it back on the arg-max's region of it
    and leaves every other face as the cut made it. A label the cut keeps somewhere is not touched."""
    n = 8
    x = np.arange(n + 1, dtype=float)
    vertices = np.r_[np.c_[x, np.zeros(n + 1), np.zeros(n + 1)], np.c_[x, np.ones(n + 1), np.zeros(n + 1)]]
    k = np.arange(n)
    faces = np.r_[np.c_[k, k + 1, n + 2 + k], np.c_[k, n + 2 + k, n + 1 + k]]
    square = np.r_[k, k]  # the square of each face
    mesh = from_arrays(vertices, faces)
    bridge = (square == 3) | (square == 4)
    p = np.where(bridge[:, None], [0.4, 0.6], [0.9, 0.1])
    unary, costs = graphcut.unary_costs(mesh, p), graphcut.smoothness_costs(mesh)
    cut, _ = graphcut.alpha_expansion(unary, mesh.face_adjacency, costs, 10.0)
    assert not (cut == 1).any()  # the cut alone takes the bridge away
    refined = graphcut.Refiner(mesh, p).refine(10.0)
    assert np.array_equal(refined, bridge.astype(np.int64))
    # a second bridge the cut keeps: the label is found after the cut, nothing is given back
    far = (square == 0)
    p2 = np.where(far[:, None], [0.01, 0.99], p)
    unary2 = graphcut.unary_costs(mesh, p2)
    cut2, _ = graphcut.alpha_expansion(unary2, mesh.face_adjacency, costs, 10.0)
    assert (cut2[far] == 1).all() and not (cut2[bridge] == 1).any()  # the end kept, the bridge still taken
    assert np.array_equal(graphcut.Refiner(mesh, p2).refine(10.0), cut2)


def test_the_glasses_bridge_survives_the_cut(psb_root):
    """PSB Glasses 41 with the bundled model: the network labels most of the bridge between the lenses
    "middle" and the cut alone takes every face of it; the refined labels keep one of the network's regions
    of it, faces it labelled middle, and the lenses stay two parts."""
    from sfcn_core import partition
    from sfcn_core.pipeline import load_default_models, segment

    mesh = load_mesh(psb_root / "Glasses" / "41.off")
    seg = segment(mesh, load_default_models(), category="Glasses")
    names = [n.split("/")[-1] for n in seg.label_names]
    middle, lens = names.index("middle"), names.index("lens")
    refiner = seg.refiner
    cut, _ = graphcut.alpha_expansion(refiner._unary, refiner._pairs, refiner._costs, seg.smoothness,
                                      refiner._start, label_costs=refiner._label_costs)
    assert not (refiner.considered[cut] == middle).any()
    kept = seg.refined == middle
    assert kept.any() and (seg.predicted[kept] == middle).all()
    assert len(np.unique(partition.parts(mesh, seg.predicted)[kept])) == 1
    parts = partition.parts(mesh, seg.refined)
    assert len(np.unique(parts[seg.refined == lens])) == 2
