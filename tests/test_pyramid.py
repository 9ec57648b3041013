"""Tests of sfcn_core.pyramid on real sample meshes and small constructed ones."""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph

from sfcn_core import cache
from sfcn_core import pyramid as P
from sfcn_core.mesh import from_arrays
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path


# -- meshes -----------------------------------------------------------------------------------------
def grid_mesh(nx=24, ny=20, bump=0.0):
    """A triangulated rectangle (2 * nx * ny faces); bump > 0 makes it wavy so weights differ."""
    x, y = np.meshgrid(np.arange(nx + 1, dtype=float), np.arange(ny + 1, dtype=float), indexing="ij")
    z = bump * np.sin(0.7 * x) * np.cos(0.5 * y)
    vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return from_arrays(vertices, faces)


def concatenate(*meshes):
    vertices, faces, offset = [], [], 0
    for m in meshes:
        vertices.append(m.vertices)
        faces.append(m.faces + offset)
        offset += m.n_vertices
    return from_arrays(np.concatenate(vertices), np.concatenate(faces))


@pytest.fixture(scope="module")
def human(sample_mesh_path):
    return load_mesh(sample_mesh_path)


@pytest.fixture(scope="module")
def human_pyramid(human):
    return P.build_pyramid(human)


# -- helpers ----------------------------------------------------------------------------------------
def orders_of(pyramid):
    return P.balanced_orders(pyramid.parents, pyramid.graphs[-1].shape[0])


def check_invariants(mesh, pyramid):
    """Everything the contract promises about one pyramid."""
    f, levels, perm = mesh.n_faces, pyramid.levels, pyramid.perm
    assert pyramid.n_faces == f
    assert perm.dtype == np.int64 and pyramid.inverse.dtype == np.int64
    assert pyramid.h == pyramid.graphs[-1].shape[0] * 2**levels
    assert pyramid.h % 4 ** (levels // 2) == 0
    real = perm[perm >= 0]
    assert np.array_equal(np.sort(real), np.arange(f)), "each real face exactly once"
    assert np.all(perm[perm < 0] == -1), "fakes are marked -1"
    assert np.array_equal(perm[pyramid.inverse], np.arange(f))
    orders = orders_of(pyramid)
    assert np.array_equal(orders[0], perm)
    for level in range(1, levels + 1):
        fine, coarse, parent = orders[level - 1], orders[level], pyramid.parents[level - 1]
        assert fine.size == 2 * coarse.size
        pairs = fine.reshape(-1, 2)
        fake = coarse < 0
        assert np.all(pairs[fake] == -1), "fake nodes have only fake children"
        assert np.all(pairs[~fake, 0] >= 0), "a real node has a real first child"
        has = pairs >= 0
        assert np.all(parent[pairs[has]] == np.broadcast_to(coarse[:, None], pairs.shape)[has])
        # every node of the level appears exactly once
        n_level = pyramid.graphs[level - 1].shape[0]
        assert np.array_equal(np.sort(fine[fine >= 0]), np.arange(n_level))
    for s, nb in enumerate(pyramid.neighbours):
        order = orders[2 * s]
        assert nb.shape == (pyramid.h // 4**s, pyramid.n_neighbours)
        assert nb.min() >= -1 and nb.max() < nb.shape[0]
        assert np.all(nb[order < 0] == -1), "fake nodes have no neighbours"
        hit = nb >= 0
        assert np.all(order[nb[hit]] >= 0), "neighbours are real nodes"
        assert not np.any(nb == np.arange(nb.shape[0])[:, None]), "the source is excluded"
        # padding only at the end of a row, no repeats
        assert np.all(np.diff(hit.astype(int), axis=1) <= 0)
        sorted_rows = np.sort(np.where(hit, nb, -np.arange(1, nb.shape[1] + 1)), axis=1)
        assert np.all(np.diff(sorted_rows, axis=1) != 0)


def reference_bfs(graph, source, n):
    """Queue BFS, adjacency lists in decreasing weight then index order; the first n nodes after source."""
    graph = graph.tocsr()
    seen, queue, found = {source}, deque([source]), []
    while queue and len(found) < n:
        node = queue.popleft()
        lo, hi = graph.indptr[node], graph.indptr[node + 1]
        nbrs, w = graph.indices[lo:hi], graph.data[lo:hi]
        for k in np.lexsort((nbrs, -w)):
            nb = int(nbrs[k])
            if nb not in seen:
                seen.add(nb)
                found.append(nb)
                queue.append(nb)
    found = found[:n]
    return found + [-1] * (n - len(found))


def check_matching(graph, mate):
    n = graph.shape[0]
    assert np.array_equal(mate[mate], np.arange(n)), "mate is an involution"
    matched = np.flatnonzero(mate != np.arange(n))
    assert np.all(np.asarray(graph[matched, mate[matched]]).reshape(-1) > 0), "pairs are adjacent"
    single = mate == np.arange(n)
    coo = graph.tocoo()
    assert not np.any(single[coo.row] & single[coo.col]), "maximal: no two adjacent singletons"


# -- face graph -------------------------------------------------------------------------------------
def test_edge_weights_large_when_flat_small_when_folded():
    w = P.edge_weights(np.array([0.0, 0.1, np.pi / 2, np.pi - 1e-9, np.pi]))
    assert w[0] == pytest.approx(-np.log(P.EPS)) and np.isfinite(w[0]) and w[0] > 15
    assert np.all(np.diff(w) <= 0)
    assert w[2] == pytest.approx(np.log(2), rel=1e-5)
    assert w[-1] == P.EPS and np.all(w > 0)


def test_face_graph_matches_mesh_adjacency(human):
    g = P.face_graph(human)
    assert g.shape == (human.n_faces, human.n_faces)
    assert (g - g.T).nnz == 0 and g.diagonal().max() == 0
    assert g.nnz == 2 * human.face_adjacency.shape[0]
    a, b = human.face_adjacency[7]
    assert g[a, b] == pytest.approx(P.edge_weights(human.face_adjacency_angle[7:8])[0])


# -- matching ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [lambda: grid_mesh(30, 30, bump=0.6),
                                  lambda: load_mesh(resource_path("samples", "human_9.off"))])
def test_matchings_valid_and_close_to_sequential_reference(make):
    mesh = make()
    graph = P.face_graph(mesh)
    counts = {}
    for name, matching in [("seq", P.sequential_matching), ("hand", P.handshake_matching),
                           ("graclus", P.graclus_matching)]:
        g, sizes = graph, []
        rng = np.random.default_rng(3)
        for _ in range(4):
            mate = matching(g, rng)
            check_matching(g, mate)
            _, g = P.contract(g, mate)
            sizes.append(g.shape[0])
        counts[name] = np.array(sizes)
    # the handshake rounds give about as many clusters as the thesis's sequential loop
    assert np.all(np.abs(counts["hand"] / counts["seq"] - 1) < 0.08), counts
    # augmenting paths only ever remove singletons
    assert np.all(counts["graclus"] <= counts["hand"]), counts
    assert counts["graclus"][0] < counts["hand"][0]


def path_graph(weights):
    n = len(weights) + 1
    return P._symmetric_csr(np.arange(n - 1), np.arange(1, n), np.asarray(weights, dtype=float), n)


def test_augment_keeps_pairs_and_removes_singletons():
    # a path of 4 nodes matched in the middle: augmenting gives two pairs at the ends
    g = path_graph([1.0, 5.0, 1.0])
    mate = P.handshake_matching(g, np.random.default_rng(0))
    assert mate.tolist() == [0, 2, 1, 3]
    assert P.augment_matching(g, mate, np.random.default_rng(0)).tolist() == [1, 0, 3, 2]
    # a path of 6 nodes with the two strong edges matched: only a length-5 path pairs the ends
    g = path_graph([1.0, 5.0, 1.0, 5.0, 1.0])
    mate = P.handshake_matching(g, np.random.default_rng(0))
    assert mate.tolist() == [0, 2, 1, 4, 3, 5]
    assert P.augment_matching(g, mate, np.random.default_rng(0), max_pairs=1).tolist() == mate.tolist()
    assert P.augment_matching(g, mate, np.random.default_rng(0), max_pairs=2).tolist() == [1, 0, 3, 2, 5, 4]


def test_augmented_matching_on_a_real_mesh_is_valid_and_fills_in(human):
    g = P.face_graph(human)
    plain = P.handshake_matching(g, np.random.default_rng(0))
    better = P.augment_matching(g, plain, np.random.default_rng(0))
    check_matching(g, better)
    n_single = lambda mate: int(np.count_nonzero(mate == np.arange(mate.size)))  # noqa: E731
    assert n_single(better) < 0.6 * n_single(plain)
    # every node matched before stays matched (augmenting only ever adds nodes to the matching)
    assert np.all(better[plain != np.arange(plain.size)] != np.flatnonzero(plain != np.arange(plain.size)))


def test_contract_sums_weights_and_drops_self_loops():
    # square 0-1-2-3-0 with a diagonal 0-2; clusters {0,1}, {2,3}
    g = P._symmetric_csr(np.array([0, 1, 2, 3, 0]), np.array([1, 2, 3, 0, 2]), np.array([1.0, 2, 3, 4, 5]), 4)
    parent, coarse = P.contract(g, np.array([1, 0, 3, 2]))
    assert parent.tolist() == [0, 0, 1, 1]
    assert coarse.shape == (2, 2) and coarse.diagonal().max() == 0
    assert coarse[0, 1] == pytest.approx(2 + 4 + 5) and coarse[1, 0] == pytest.approx(11)


# -- the pyramid ------------------------------------------------------------------------------------
def test_human_pyramid_invariants(human, human_pyramid):
    check_invariants(human, human_pyramid)
    assert human_pyramid.levels == 10 and len(human_pyramid.neighbours) == 5
    assert human_pyramid.n_neighbours == P.DEFAULT_N_NEIGHBOURS
    assert human_pyramid.fake_share < 0.2  # augmented matching: 6 coarsest nodes (the floor); plain: 11


def test_pooling_by_four_equals_pooling_through_the_cluster_tree(human, human_pyramid):
    p = human_pyramid
    signal = np.random.default_rng(0).random((human.n_faces, 2)) + 0.5  # positive: fake zeros never win
    pooled = p.permute(signal)
    orders = orders_of(p)
    cluster = np.arange(human.n_faces)
    for s in range(1, p.levels // 2 + 1):
        pooled = pooled.reshape(-1, 4, 2).max(axis=1)
        cluster = p.parents[2 * s - 1][p.parents[2 * s - 2][cluster]]
        expected = np.zeros((orders[2 * s].size, 2))
        node_max = np.zeros((p.graphs[2 * s].shape[0], 2))
        np.maximum.at(node_max, cluster, signal)
        real = orders[2 * s] >= 0
        expected[real] = node_max[orders[2 * s][real]]
        np.testing.assert_array_equal(pooled, expected)


def test_permute_unpermute_numpy_and_torch(human, human_pyramid):
    import torch

    p = human_pyramid
    values = np.random.default_rng(1).random((human.n_faces, 3)).astype(np.float32)
    permuted = p.permute(values)
    assert permuted.shape == (p.h, 3) and permuted.dtype == np.float32
    assert np.all(permuted[p.perm < 0] == 0)
    np.testing.assert_array_equal(permuted[p.inverse], values)
    np.testing.assert_array_equal(p.unpermute(permuted), values)
    t = p.permute(torch.from_numpy(values))
    assert isinstance(t, torch.Tensor) and np.array_equal(t.numpy(), permuted)
    np.testing.assert_array_equal(p.unpermute(t).numpy(), values)
    assert p.permute(values[:, 0]).shape == (p.h,)
    with pytest.raises(ValueError, match=rf"\({human.n_faces}, C\)"):
        p.permute(values[:-1])
    with pytest.raises(ValueError, match=rf"\({p.h}, C\)"):
        p.unpermute(values)


@pytest.mark.parametrize("bump", [0.0, 0.6])
def test_neighbourhoods_equal_reference_bfs_on_grid(bump):
    mesh = grid_mesh(16, 12, bump=bump)
    p = P.build_pyramid(mesh, levels=6, n_neighbours=10)
    check_invariants(mesh, p)
    orders = orders_of(p)
    for s in range(3):
        graph, order = p.graphs[2 * s], orders[2 * s]
        position = np.full(graph.shape[0] + 1, -1)
        position[order[order >= 0]] = np.flatnonzero(order >= 0)
        for j in np.flatnonzero(order >= 0):
            expected = position[reference_bfs(graph, int(order[j]), 10)]
            assert p.neighbours[s][j].tolist() == expected.tolist(), (s, j)


def test_neighbourhoods_equal_reference_bfs_on_real_mesh(human, human_pyramid):
    p, orders = human_pyramid, orders_of(human_pyramid)
    picks = np.random.default_rng(2).choice(human.n_faces, 300, replace=False)
    for face in picks:  # stage 0: the BFS of faces, in permuted positions
        expected = [p.inverse[x] if x >= 0 else -1 for x in reference_bfs(p.graphs[0], int(face), 8)]
        assert p.neighbours[0][p.inverse[face]].tolist() == expected
    order = orders[4]
    for j in np.flatnonzero(order >= 0)[:200]:  # stage 2: coarse nodes with weighted ties
        position = {int(node): k for k, node in enumerate(order) if node >= 0}
        expected = [position[x] if x >= 0 else -1 for x in reference_bfs(p.graphs[4], int(order[j]), 8)]
        assert p.neighbours[2][j].tolist() == expected


def test_first_neighbours_of_a_face_are_its_adjacent_faces(human, human_pyramid):
    p = human_pyramid
    adjacency = human.face_adjacency_matrix
    for face in range(0, human.n_faces, 97):
        row = p.neighbours[0][p.inverse[face]]
        adjacent = set(adjacency[face].indices.tolist())
        assert set(p.perm[row[: len(adjacent)]].tolist()) == adjacent


def test_deterministic_for_a_seed(human, human_pyramid):
    again = P.build_pyramid(human)
    assert np.array_equal(again.perm, human_pyramid.perm)
    for a, b in zip(again.neighbours, human_pyramid.neighbours):
        assert np.array_equal(a, b)
    other = P.build_pyramid(grid_mesh(20, 20), seed=5)  # a flat grid is all ties: the seed decides them
    assert not np.array_equal(other.perm, P.build_pyramid(grid_mesh(20, 20), seed=6).perm)
    assert np.array_equal(other.perm, P.build_pyramid(grid_mesh(20, 20), seed=5).perm)


# -- awkward meshes ---------------------------------------------------------------------------------
def test_tiny_meshes():
    one = from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    p = P.build_pyramid(one)
    check_invariants(one, p)
    assert p.h == 1024 and p.perm[0] == 0 and np.count_nonzero(p.perm >= 0) == 1
    assert np.all(p.neighbours[0] == -1)
    tetra = from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    p = P.build_pyramid(tetra, n_neighbours=8)
    check_invariants(tetra, p)
    assert p.h == 1024
    row = p.neighbours[0][p.inverse[0]]
    assert sorted(p.perm[row[:3]].tolist()) == [1, 2, 3] and np.all(row[3:] == -1)


def test_several_components_and_an_isolated_face(human):
    lone = from_arrays([[50, 50, 50], [51, 50, 50], [50, 51, 50]], [[0, 1, 2]])
    mesh = concatenate(grid_mesh(10, 10, bump=0.3), lone, grid_mesh(6, 4))
    assert mesh.n_components == 3
    p = P.build_pyramid(mesh)
    check_invariants(mesh, p)
    assert p.graphs[-1].shape[0] == 1  # the proximity edges join the three parts
    comp = mesh.face_components
    prox = p.proximities[0].tocoo()
    assert prox.nnz and np.all(comp[prox.row] != comp[prox.col]), "proximity edges only join components"
    # a face whose real neighbourhood is full keeps it; the others are filled across the gaps
    row = p.neighbours[0][p.inverse]  # (F, n) in positions
    faces = np.where(row >= 0, p.perm[row], -1)
    real = P.bfs_neighbourhoods(p.graphs[0], 8)
    full = (real >= 0).all(axis=1)
    assert full.sum() > 200 and np.array_equal(faces[full], real[full])
    isolated = 200  # the lone triangle comes after the 200 faces of the first grid
    assert np.all(faces[isolated] >= 0) and np.all(comp[faces[isolated]] != comp[isolated])


def test_parts_that_touch_are_joined_in_the_face_graph(human):
    """human_9 in two halves with their own vertices, one moved by 0.1% of the diagonal: the face graph
    joins them where they touch, so there is one component and faces along the cut have neighbours on
    the other side in stage 0; a mesh in one part gets its edge adjacency alone."""
    assert human.face_contacts.shape == (0, 2)
    plain = P._symmetric_csr(*human.face_adjacency.T, P.edge_weights(human.face_adjacency_angle), human.n_faces)
    assert (P.face_graph(human) != plain).nnz == 0
    half = (human.face_centroids[:, 0] > np.median(human.face_centroids[:, 0])).astype(int)
    diagonal = np.linalg.norm(np.ptp(human.vertices, axis=0))
    vertices = np.r_[human.vertices, human.vertices + 1e-3 * diagonal * np.array([0.6, 0.0, 0.8])]
    split = from_arrays(vertices, human.faces + half[:, None] * human.n_vertices)
    contacts = split.face_contacts
    assert contacts.shape[0] > 50 and np.all(half[contacts[:, 0]] != half[contacts[:, 1]])
    graph = P.face_graph(split)
    assert scipy.sparse.csgraph.connected_components(graph, directed=False)[0] == human.n_components
    p = P.build_pyramid(split)
    check_invariants(split, p)
    row = p.neighbours[0][p.inverse]
    faces = np.where(row >= 0, p.perm[row], -1)
    crossing = np.any((faces >= 0) & (half[np.maximum(faces, 0)] != half[:, None]), axis=1)
    assert crossing.sum() >= contacts.shape[0] // 2


def split_into_pieces(mesh, n_pieces, seed=0):
    """The mesh cut into loose pieces: faces grouped by their nearest of n_pieces random seed faces, every
    group given its own copies of its vertices (same triangles, no shared edge between groups), in an
    exploded view (each piece moved away from the middle by half its centre's distance) so that pieces do
    not touch (touching ones are joined by `Mesh.face_contacts`:
    test_parts_that_touch_are_joined_in_the_face_graph)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    centroids = mesh.face_centroids
    _, group = cKDTree(centroids[rng.choice(mesh.n_faces, n_pieces, replace=False)]).query(centroids)
    key = group[:, None] * mesh.n_vertices + mesh.faces  # a vertex per (group, vertex)
    unique, inverse = np.unique(key.reshape(-1), return_inverse=True)
    vertices = mesh.vertices[unique % mesh.n_vertices]
    piece = unique // mesh.n_vertices
    centre = np.stack([np.bincount(piece, vertices[:, k]) for k in range(3)], axis=1) / np.bincount(piece)[:, None]
    return from_arrays(vertices + 0.5 * (centre[piece] - vertices.mean(axis=0)), inverse.reshape(-1, 3))


def padded(n):
    return -(-n // 1024) * 1024


@pytest.mark.parametrize("pieces", [40, 600])
def test_real_mesh_in_many_pieces_keeps_h_near_the_face_count(human, pieces):
    mesh = split_into_pieces(human, pieces)
    assert mesh.n_faces == human.n_faces and mesh.n_components >= pieces
    p = P.build_pyramid(mesh)
    check_invariants(mesh, p)
    assert p.h <= 4 * padded(mesh.n_faces)  # one coarsest node per piece would be >= 1024 * pieces
    assert p.graphs[-1].shape[0] < mesh.n_components / 4
    joined = p.graphs[0] + p.proximities[0]
    assert scipy.sparse.csgraph.connected_components(joined, directed=False)[0] == 1
    # the parts of the real graph: edge adjacency, and contacts where sub-pieces of a piece touch
    comp = scipy.sparse.csgraph.connected_components(p.graphs[0], directed=False)[1]
    prox = p.proximities[0].tocoo()
    assert np.all(comp[prox.row] != comp[prox.col])
    # clusters now cross pieces: the coarse stages see across the cuts
    cluster = np.arange(mesh.n_faces)
    for parent in p.parents:
        cluster = parent[cluster]
    assert np.unique(cluster).size == p.graphs[-1].shape[0] < np.unique(comp).size
    # real adjacency wins: level 0 keeps every pair of the plain matching, and adds pairs only along
    # proximity edges between faces that it left single
    plain_parent = P.coarsen(p.graphs[0], 1, seed=0)[1][0]

    def pairs(parent):
        by_cluster = np.argsort(parent, kind="stable")
        same = parent[by_cluster[1:]] == parent[by_cluster[:-1]]
        return np.stack([by_cluster[:-1][same], by_cluster[1:][same]], axis=1)

    new_pairs, old_pairs = pairs(p.parents[0]), pairs(plain_parent)
    across = comp[new_pairs[:, 0]] != comp[new_pairs[:, 1]]
    assert np.array_equal(new_pairs[~across], old_pairs)
    n = mesh.n_faces
    assert np.all(np.isin(new_pairs[across] @ [n, 1], prox.row * n + prox.col)), "pairs across join by proximity"
    # pooling a per-face signal by 4 still equals pooling through the cluster tree
    signal = np.random.default_rng(1).random(mesh.n_faces) + 0.5
    pooled = p.permute(signal)
    orders = orders_of(p)
    cluster = np.arange(mesh.n_faces)
    for s in range(1, p.levels // 2 + 1):
        pooled = pooled.reshape(-1, 4).max(axis=1)
        cluster = p.parents[2 * s - 1][p.parents[2 * s - 2][cluster]]
        node_max = np.zeros(p.graphs[2 * s].shape[0])
        np.maximum.at(node_max, cluster, signal)
        real = orders[2 * s] >= 0
        assert np.array_equal(pooled[real], node_max[orders[2 * s][real]]) and np.all(pooled[~real] == 0)


def test_triangle_soup_pyramid():
    rng = np.random.default_rng(0)
    corners = rng.normal(size=(3000, 1, 3)) + 0.05 * rng.normal(size=(3000, 3, 3))
    soup = from_arrays(corners.reshape(-1, 3), np.arange(9000).reshape(-1, 3))
    p = P.build_pyramid(soup)
    check_invariants(soup, p)
    assert p.h <= 4 * padded(3000)
    assert p.graphs[1].shape[0] < 0.6 * 3000, "no real edge: the faces pair up along proximity edges"
    assert np.all(p.neighbours[0][p.inverse] >= 0), "every face gets neighbours across the gaps"


@pytest.mark.parametrize("name, seed, levels, digest", [
    ("glasses_52", 0, 10, "ce0e23b66a917738b7f8a3a99830e860ee54305d9da19ea0f4cdb1f1c15a9784"),
    ("glasses_52", 3, 6, "e026875234b4a539d5fdd6cd5e8461f3222d65fad618a11b83217ec9348488e1"),
    ("octopus_125", 0, 10, "fcaf773868ce5afd959d0433962d6cfc828b12d68f33ea46abbf06e3d295a6c9"),
])
def test_single_component_pyramids_unchanged(sample_mesh_path, name, seed, levels, digest):
    """One-component meshes keep the pyramids of the code before proximity edges (commit 2873cde) bit
    for bit: the bundled model was trained on them. Digest: sha256 of perm, inverse and the neighbour
    arrays (to_arrays() keys sorted, the header left out: it holds PYRAMID_VERSION, bumped for the cache)."""
    import hashlib

    mesh = load_mesh(sample_mesh_path.parent / f"{name}.off")
    assert mesh.n_components == 1 and P.proximity_graph(mesh) is None
    p = P.build_pyramid(mesh, levels=levels, seed=seed)
    assert p.proximities is None
    arrays = p.to_arrays()
    data = b"".join(np.ascontiguousarray(arrays[k]).tobytes() for k in sorted(arrays) if k != "header")
    got = hashlib.sha256(data).hexdigest()
    assert got == digest


def test_non_manifold_edge():
    # four triangles on one edge (0, 1), plus one more on the side of the first
    vertices = [[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1], [0.5, 0, -1], [1.5, 1, 0]]
    faces = [[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5], [1, 6, 2]]
    mesh = from_arrays(vertices, faces)
    p = P.build_pyramid(mesh, levels=4, n_neighbours=4)
    check_invariants(mesh, p)
    row = p.perm[p.neighbours[0][p.inverse[1]]]
    assert sorted(row[:3].tolist()) == [0, 2, 3] and row[3] == 4  # the non-manifold fan, then one hop more


def test_bad_settings():
    mesh = grid_mesh(3, 3)
    for levels in (0, 3, 2.5):
        with pytest.raises(P.PyramidError, match="levels"):
            P.build_pyramid(mesh, levels=levels)
    with pytest.raises(P.PyramidError, match="n_neighbours"):
        P.build_pyramid(mesh, n_neighbours=0)


# -- cache and arrays -------------------------------------------------------------------------------
def test_arrays_round_trip_and_validation(human, human_pyramid):
    arrays = human_pyramid.to_arrays()
    back = P.Pyramid.from_arrays(arrays)
    assert back.graphs is None and back.n_faces == human.n_faces and back.levels == 10
    assert np.array_equal(back.perm, human_pyramid.perm)
    assert all(np.array_equal(a, b) for a, b in zip(back.neighbours, human_pyramid.neighbours))
    broken = dict(arrays, perm=np.where(arrays["perm"] == 5, 6, arrays["perm"]))
    with pytest.raises(P.PyramidError, match="each of the"):
        P.Pyramid.from_arrays(broken)
    with pytest.raises(P.PyramidError, match="neighbours\\[1\\]"):
        P.Pyramid.from_arrays(dict(arrays, neighbours_1=arrays["neighbours_1"][:-1]))
    with pytest.raises(P.PyramidError, match="incomplete"):
        P.Pyramid.from_arrays({k: v for k, v in arrays.items() if k != "neighbours_4"})


def test_mesh_pyramid_caches_and_rejects_bad_entries(human):
    mesh = grid_mesh(12, 9, bump=0.4)
    first = P.mesh_pyramid(mesh, levels=6, n_neighbours=5)
    assert first.graphs is not None  # computed
    second = P.mesh_pyramid(mesh, levels=6, n_neighbours=5)
    assert second.graphs is None and np.array_equal(second.perm, first.perm)  # from the cache
    key = cache.make_key(mesh.content_hash, 6, 5, 0, P.PYRAMID_VERSION)
    bad = first.to_arrays()
    bad["inverse"] = np.roll(bad["inverse"], 1)
    cache.save("pyramid", key, bad)
    third = P.mesh_pyramid(mesh, levels=6, n_neighbours=5)
    assert third.graphs is not None and np.array_equal(third.inverse, first.inverse)  # recomputed
    assert P.mesh_pyramid(mesh, levels=6, n_neighbours=5).graphs is None  # and stored again
    other = P.mesh_pyramid(mesh, levels=6, n_neighbours=3)
    assert other.n_neighbours == 3
