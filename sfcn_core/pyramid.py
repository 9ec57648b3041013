"""The graph pyramid (thesis 3.1-3.3.1): the mesh as a face graph, coarsened Graclus-style 10 times, laid out
as a balanced binary tree so that pooling by 4 is a plain 1D max-pool, with breadth-first neighbourhoods for
the convolutions of each stage.

Face graph (3.1.3): nodes are triangles, edges join triangles that share an edge (every pair on a
non-manifold edge), weight ``w = -log(theta / pi + EPS)`` with theta the angle between the two normals
(0 = flat). ``EPS = float32 eps`` (1.2e-7), so a flat pair weighs -log(EPS) = 15.9, large but finite.
Weights are floored at ``EPS``: a folded-back pair (theta = pi) would otherwise weigh -log(1 + EPS) < 0,
and a non-positive weight would break the degree normalisation while the two faces still touch.

Coarsening (3.1.1): at each level nodes are matched in pairs by the normalised weight
``e(u,v)/d(u) + e(u,v)/d(v)``, d the weighted degree; unmatched nodes are singletons; the coarse graph sums
the weights between clusters and drops self loops.
Deviations from the thesis, both documented with figures in BENCHMARKS.md (bench/bench_pyramid.py):
1. Speed. The thesis visits unmarked nodes one by one in a random order (a Python loop over every node,
   slow on a large mesh). Here the matching is built in vectorised rounds of handshakes: every unmarked node
   proposes to its unmarked neighbour of largest normalised weight (ties broken by a seeded random order of
   the edges), mutual proposals are matched, repeat until no unmarked node has an unmarked neighbour. This
   is the locally-dominant matching (the same as visiting edges in decreasing normalised weight); it is
   maximal like the thesis's and gives about as many clusters per level (`sequential_matching` is the
   thesis's loop, kept as the reference). Seeds only decide exact ties.
2. Fewer fake nodes. A singleton at level l costs 2**l fake leaves, and the plain matching leaves enough
   singletons per level that much of h was fake on the PSB meshes. `augment_matching` then
   rematches along augmenting paths through up to AUGMENT_PAIRS matched pairs (u - (v w) - x becomes
   (u v) (w x)), best gain of normalised weight first. Clusters stay pairs of adjacent nodes, so the tree,
   the pooling and the thesis's weighting are unchanged; only fewer nodes are left alone.

Balanced tree and permutation (3.1.2): from the coarsest level down, each node owns two slots one level
finer: its two children, or a singleton child and a fake node; a fake node has two fake children. Reading
the slots of level 0 gives ``perm (h,)``, ``h = n_coarsest * 2**levels``: the real face at each position or
-1 for a fake. Positions ``2p, 2p+1`` of level l-1 are the children of position p of level l, so positions
``4j..4j+3`` of stage s-1 (graph level 2s-2) pool into position j of stage s (graph level 2s).

Several components (not in the thesis). Graclus never merges nodes that share no edge, so each connected
component used to end as its own coarsest node (>= 2**levels = 1024 rows of h each: a soup of n triangles
gave h >= 1024 n) and separate parts (a chair's loose legs) never met in the coarse stages. A mesh of several
components therefore gets weak proximity edges (`proximity_graph`): each component joined to the closest
faces of other components (the nearest face centroids), to its PROXIMITY_COMPONENT_K nearest components
by centroid, and, where that leaves groups apart, each group to its nearest group until all are joined
(vectorised cKDTree queries; the loop over rounds at least halves the groups each time). They are kept
apart from the face graph so that real adjacency always wins: at each level the matching runs on the
real graph exactly as above, and only the nodes it left single are then matched among themselves along
proximity edges (same matching, same seeded generator); both graphs are coarsened with the same
clusters. A soup or a mesh cut into hundreds of pieces then gets h proportional to F, like a single
component (BENCHMARKS.md, "Graph pyramid"). Neighbourhoods: on stage 0 a face keeps its BFS over real adjacency,
and only the padding of a face with fewer than n reachable faces (a small part, a loose triangle) is
filled from a BFS over the augmented graph (real plus proximity edges, proximity weights scaled below the
lightest real edge so each adjacency list visits real edges first): a loose piece then convolves with its
nearest surroundings instead of zeros, which is information across a gap, not along the surface, but
better than nothing for a piece too small to have its own context. Stages 1 and later run the BFS on the
coarsened augmented graph, so the coarse stages see across parts. A single-component mesh has no
proximity edges and its pyramid is bit-for-bit that of the code before this (tests pin digests);
PYRAMID_VERSION went to 3 only so that cached pyramids of multi-component meshes are recomputed. Parts that
touch without sharing vertices are not several components here: `face_graph` joins them where they touch
(`Mesh.face_contacts`) with real edges, so stage 0's neighbourhoods and the matching cross the contact as
they cross an edge (the features' geodesics do the same; BENCHMARKS.md, "Parts that touch").

Neighbourhoods (3.2.1, 3.3.1): on graph levels 0, 2, ..., levels-2 (stages s = 0..levels/2-1), the first
``n_neighbours`` nodes reached by a breadth-first search from each node, the source excluded, in the order
of a queue-based BFS whose adjacency lists are sorted by decreasing edge weight, then node index. Entries
are positions in that stage's permuted order. Padding rule: a row is padded with -1 where fewer nodes are
reachable (a small component) and is all -1 for a fake node; the network gathers a zero row for -1 and
sorts padding last, so padding adds nothing to the convolution, like the zero features of fake nodes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse

from . import cache
from .errors import SFCNError

EPS = float(np.finfo(np.float32).eps)
DEFAULT_LEVELS = 10
DEFAULT_N_NEIGHBOURS = 8
AUGMENT_PAIRS = 2  # paths of length 3 and 5; longer ones cost coarsening time for no gain (BENCHMARKS.md)
PROXIMITY_FACE_K = 8  # nearest face centroids searched for gaps between components
PROXIMITY_COMPONENT_K = 4  # nearest components (by centroid) joined to each component
PROXIMITY_DENSE = 1024  # groups of joined components joined by a dense minimum spanning tree at most
# bump when the output of build_pyramid changes: old cache entries are then ignored (3: proximity edges for
# meshes of several components; single-component output unchanged)
PYRAMID_VERSION = 3


class PyramidError(SFCNError, ValueError):
    """The one error of this module: bad settings, or stored pyramid arrays that do not fit together."""


# -- face graph ------------------------------------------------------------------------------------
def edge_weights(theta: np.ndarray) -> np.ndarray:
    """Graph weights (A,) from normal angles theta (A,) in [0, pi]: -log(theta/pi + EPS), floored at EPS."""
    theta = np.asarray(theta, dtype=np.float64)
    return np.maximum(-np.log(theta / np.pi + EPS), EPS)


def face_graph(mesh) -> scipy.sparse.csr_matrix:
    """(F, F) symmetric csr of dihedral weights between faces that share an edge, and between faces of
    parts that touch (`Mesh.face_contacts`, weighed by the angle between their normals, whichever way they
    face, as if they shared an edge); no diagonal."""
    a, b = mesh.face_adjacency.T
    w = edge_weights(mesh.face_adjacency_angle)
    contacts = mesh.face_contacts
    if contacts.shape[0]:
        normals = mesh.face_normals
        cosine = np.abs(np.einsum("ij,ij->i", normals[contacts[:, 0]], normals[contacts[:, 1]]))
        a, b = np.r_[a, contacts[:, 0]], np.r_[b, contacts[:, 1]]
        w = np.r_[w, edge_weights(np.arccos(np.clip(cosine, 0.0, 1.0)))]
    return _symmetric_csr(a, b, w, mesh.n_faces)


def _symmetric_csr(a, b, w, n) -> scipy.sparse.csr_matrix:
    g = scipy.sparse.coo_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()
    g.sum_duplicates()
    return g


# -- proximity edges between components -------------------------------------------------------------
def proximity_graph(mesh, graph: scipy.sparse.csr_matrix | None = None):
    """Weak edges joining the connected components of the face graph, for coarsening and padding only.

    graph: the mesh's `face_graph` (computed when None). Returns None for a single component (nothing to
    join), else an (F, F) symmetric csr whose edges join faces of different components, weight
    ``s / (s + gap)`` in (0, 1], gap the distance between the two face centroids and s the mean distance
    from a face centroid to its nearest other face centroid. Edges (at most one per pair of components):
    1. gap pairs: among the PROXIMITY_FACE_K nearest face centroids of every face, those of another
       component; per pair of components the closest such pair of faces (where parts nearly touch);
    2. component neighbours: each component to its PROXIMITY_COMPONENT_K nearest components by centroid
       (component centroid: the mean of its face centroids), between the faces closest to those centroids;
    3. connection: while the components are not all joined, each group of joined components is joined
       to its PROXIMITY_COMPONENT_K nearest groups (by group centroid, between the faces closest to the
       centroids of the components closest to the group centroids), plus a minimum spanning tree over the
       groups once there are at most PROXIMITY_DENSE of them. Each round at least halves the number of
       groups; the spanning tree ends the loop.
    All queries are vectorised cKDTree queries over all faces or all components."""
    from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
    from scipy.spatial import cKDTree

    graph = face_graph(mesh) if graph is None else graph
    n_faces = graph.shape[0]
    n_comp, comp = connected_components(graph, directed=False)
    if n_comp <= 1:
        return None
    comp = comp.astype(np.int64)
    centroids = np.asarray(mesh.face_centroids, dtype=np.float64)
    tree = cKDTree(centroids)
    k = min(PROXIMITY_FACE_K + 1, n_faces)
    dist, near = tree.query(centroids, k=k)
    dist, near = dist.reshape(n_faces, k), near.reshape(n_faces, k)
    scale = float(np.mean(dist[:, 1])) if k > 1 else 0.0
    source = np.repeat(np.arange(n_faces, dtype=np.int64), k)
    near, dist = near.reshape(-1).astype(np.int64), dist.reshape(-1)
    other = comp[source] != comp[near]
    face_a, face_b, gap = [source[other]], [near[other]], [dist[other]]
    # component centroids and, for each, the face closest to it
    size = np.bincount(comp, minlength=n_comp).astype(np.float64)
    comp_centroid = np.stack([np.bincount(comp, centroids[:, i], n_comp) for i in range(3)], 1)
    comp_centroid /= size[:, None]
    to_own = np.linalg.norm(centroids - comp_centroid[comp], axis=1)
    by_comp = np.lexsort((np.arange(n_faces), to_own, comp))
    first = np.r_[True, comp[by_comp][1:] != comp[by_comp][:-1]]
    rep_face = by_comp[first]  # (n_comp,)
    comp_tree = cKDTree(comp_centroid)
    k = min(PROXIMITY_COMPONENT_K + 1, n_comp)
    cdist, cnear = comp_tree.query(comp_centroid, k=k)
    csource = np.repeat(np.arange(n_comp, dtype=np.int64), k)
    cnear, cdist = cnear.reshape(-1).astype(np.int64), cdist.reshape(-1)
    keep = cnear != csource
    face_a.append(rep_face[csource[keep]])
    face_b.append(rep_face[cnear[keep]])
    gap.append(cdist[keep])
    while True:
        a, b = np.concatenate(face_a), np.concatenate(face_b)
        joined = scipy.sparse.coo_matrix((np.ones(a.size), (comp[a], comp[b])), shape=(n_comp, n_comp))
        n_group, group = connected_components(joined, directed=False)
        if n_group == 1:
            break
        weight = np.bincount(group, size, n_group)
        g_centroid = np.stack([np.bincount(group, comp_centroid[:, i] * size, n_group)
                               for i in range(3)], 1) / weight[:, None]
        to_group = np.linalg.norm(comp_centroid - g_centroid[group], axis=1)
        by_group = np.lexsort((np.arange(n_comp), to_group, group))
        rep_comp = by_group[np.r_[True, group[by_group][1:] != group[by_group][:-1]]]  # (n_group,)
        # each group to its nearest groups (a matching on a tree of groups would leave many single)
        k = min(PROXIMITY_COMPONENT_K + 1, n_group)
        _, gn = cKDTree(g_centroid).query(g_centroid, k=k)
        ga, gb = np.repeat(np.arange(n_group, dtype=np.int64), k), gn.reshape(-1).astype(np.int64)
        ga, gb = ga[ga != gb], gb[ga != gb]
        if n_group <= PROXIMITY_DENSE:  # and a spanning tree, which joins them all in this round
            gaps = np.linalg.norm(g_centroid[:, None] - g_centroid[None], axis=2)
            # a zero distance would be no edge for the spanning tree: lift all a little
            mst = minimum_spanning_tree(np.triu(gaps + 1e-300 + scale, 1)).tocoo()
            ga, gb = np.r_[ga, mst.row], np.r_[gb, mst.col]
        gd = np.linalg.norm(g_centroid[ga] - g_centroid[gb], axis=1)
        face_a.append(rep_face[rep_comp[ga]])
        face_b.append(rep_face[rep_comp[gb]])
        gap.append(np.maximum(gd, 0.0))
    a, b, gap = np.concatenate(face_a), np.concatenate(face_b), np.concatenate(gap)
    # one edge per pair of components: the shortest gap (gap pairs come first, so they win ties)
    ca, cb = np.minimum(comp[a], comp[b]), np.maximum(comp[a], comp[b])
    order = np.lexsort((np.arange(a.size), gap, cb, ca))
    pair = (ca * n_comp + cb)[order]
    best = order[np.r_[True, pair[1:] != pair[:-1]]]
    a, b, gap = a[best], b[best], gap[best]
    s = scale if scale > 0 else 1.0
    return _symmetric_csr(a, b, s / (s + gap), n_faces)


def _augmented(graph: scipy.sparse.csr_matrix, proximity: scipy.sparse.csr_matrix) -> scipy.sparse.csr_matrix:
    """graph + proximity scaled below graph's lightest edge, so breadth-first searches visit real edges
    first in every adjacency list."""
    if graph.nnz and proximity.nnz:
        proximity = proximity * (float(graph.data.min()) / (2.0 * float(proximity.data.max())))
    return (graph + proximity).tocsr()


def fill_neighbourhoods(first: np.ndarray, more: np.ndarray) -> np.ndarray:
    """Rows of first (m, n) with their -1 padding replaced by the entries of more (m, k) not already in
    the row, in more's order. Returns (m, n) int64, -1 where both run out."""
    m, n = first.shape
    candidates = np.concatenate([first, more], axis=1)
    valid = candidates >= 0
    order = np.argsort(np.where(valid, candidates, -1), axis=1, kind="stable")
    ranked = np.take_along_axis(candidates, order, axis=1)
    repeat_ranked = np.zeros(candidates.shape, dtype=bool)
    repeat_ranked[:, 1:] = ranked[:, 1:] == ranked[:, :-1]  # stable: the first occurrence is kept
    repeat = np.empty_like(repeat_ranked)
    np.put_along_axis(repeat, order, repeat_ranked, axis=1)
    keep = valid & ~repeat
    slot = np.cumsum(keep.astype(np.int32), axis=1, dtype=np.int32) - 1  # a bool cumsum keeps the GIL, slowly
    take = keep & (slot < n)
    out = np.full((m, n), -1, dtype=np.int64)
    rows = np.broadcast_to(np.arange(m)[:, None], candidates.shape)
    out[rows[take], slot[take]] = candidates[take]
    return out


# -- matching and coarsening -----------------------------------------------------------------------
def _undirected_edges(graph: scipy.sparse.csr_matrix):
    """Upper-triangle edges (u < v) of a symmetric csr: u (M,), v (M,), w (M,)."""
    coo = scipy.sparse.triu(graph, k=1, format="coo")
    return coo.row.astype(np.int64), coo.col.astype(np.int64), coo.data.astype(np.float64)


def _normalised_weights(graph, u, v, w) -> np.ndarray:
    degree = np.asarray(graph.sum(axis=1)).reshape(-1)
    return w / degree[u] + w / degree[v]


def handshake_matching(graph: scipy.sparse.csr_matrix, rng: np.random.Generator) -> np.ndarray:
    """Vectorised Graclus-style matching of a symmetric weighted graph (n, n).

    Returns mate (n,) int64: the matched partner of each node, or the node itself for a singleton.
    Every edge gets a strict rank (normalised weight, then a seeded random order for ties), so the best
    remaining edge is always a mutual proposal and each round matches at least one pair."""
    n = graph.shape[0]
    mate = np.arange(n, dtype=np.int64)
    u, v, w = _undirected_edges(graph)
    if u.size == 0:
        return mate
    score = _normalised_weights(graph, u, v, w)
    rank = np.empty(u.size, dtype=np.int64)
    rank[np.lexsort((rng.random(u.size), score))] = np.arange(u.size)
    # directed edges sorted by (source, rank): a node's best edge is the last of its run
    src, dst, rnk = np.r_[u, v], np.r_[v, u], np.r_[rank, rank]
    order = np.lexsort((rnk, src))
    src, dst = src[order], dst[order]
    free = np.ones(n, dtype=bool)
    proposal = np.full(n, -1, dtype=np.int64)
    while src.size:
        last = np.r_[src[1:] != src[:-1], True]
        proposers, targets = src[last], dst[last]
        proposal[proposers] = targets
        mutual = proposal[targets] == proposers
        a, b = proposers[mutual], targets[mutual]
        mate[a], mate[b] = b, a
        free[a] = free[b] = False
        proposal[proposers] = -1
        alive = free[src] & free[dst]
        src, dst = src[alive], dst[alive]
    return mate


def _expand(indptr, indices, nodes):
    """All edges out of nodes (k,): (which row of nodes (K,), entry in the csr (K,))."""
    degree = indptr[nodes + 1] - indptr[nodes]
    rows = np.repeat(np.arange(nodes.size), degree)
    offsets = np.arange(rows.size) - np.repeat(np.cumsum(degree) - degree, degree)
    return rows, indptr[nodes][rows] + offsets


def _augmenting_paths(indptr, indices, keys, score, mate, single, pairs):
    """Augmenting paths u - (v1 w1) - ... - (vk wk) - x with k = pairs matched pairs and u, x singletons.

    keys (nnz,) sorted row * n + column of the csr entries. Returns nodes (P, 2k + 2) in path order and
    gain (P,), the change of summed normalised weight."""
    n = indptr.size - 1
    u = np.flatnonzero(single)  # a few per cent of the nodes: expand from them, not from every edge
    rows, entry = _expand(indptr, indices, u)
    first = ~single[indices[entry]]
    rows, entry = rows[first], entry[first]
    path = np.stack([u[rows], indices[entry]], axis=1)
    gain = score[entry]
    for step in range(pairs):
        w = mate[path[:, -1]]
        gain -= score[np.searchsorted(keys, path[:, -1] * n + w)]
        rows, entry = _expand(indptr, indices, w)
        nxt = indices[entry]
        last = step == pairs - 1
        ok = single[nxt] if last else ~single[nxt]
        ok &= ~(path[rows] == nxt[:, None]).any(axis=1) & (nxt != w[rows])
        if not last:
            ok &= ~(path[rows] == mate[nxt][:, None]).any(axis=1)
        rows, entry, nxt = rows[ok], entry[ok], nxt[ok]
        path = np.concatenate([path[rows], w[rows, None], nxt[:, None]], axis=1)
        gain = gain[rows] + score[entry]
    return path, gain


def augment_matching(graph: scipy.sparse.csr_matrix, mate: np.ndarray, rng: np.random.Generator,
                     max_pairs: int = AUGMENT_PAIRS) -> np.ndarray:
    """Fewer singletons: rematch along short augmenting paths, in vectorised rounds.

    For singletons u and x joined through matched pairs, e.g. u - (v, w) - x with edges u-v and w-x, the
    pair (v, w) becomes (u, v) and (w, x): two singletons fewer, clusters still pairs. Paths through up to
    ``max_pairs`` matched pairs are used (1: length 3, 2: length 5), shortest first. Candidates are ranked
    by the change of normalised weight (seeded random ties); a candidate is applied when it ranks first at
    all of its nodes, so each round applies at least the best one. mate (n,) as `handshake_matching`;
    returns the improved mate (a new array)."""
    graph = graph.tocsr()
    graph.sort_indices()
    mate = mate.copy()
    n = graph.shape[0]
    if graph.nnz == 0:
        return mate
    indptr, indices = graph.indptr.astype(np.int64), graph.indices.astype(np.int64)
    degree = np.asarray(graph.sum(axis=1)).reshape(-1)
    row = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    score = graph.data / degree[row] + graph.data / degree[indices]
    keys = row * n + indices  # sorted: rows are sorted by column
    pairs = 1
    while pairs <= max_pairs:
        single = mate == np.arange(n)
        path, gain = _augmenting_paths(indptr, indices, keys, score, mate, single, pairs)
        if path.shape[0] == 0:
            pairs += 1
            continue
        rank = np.empty(gain.size, dtype=np.int64)
        rank[np.lexsort((rng.random(gain.size), gain))] = np.arange(gain.size)
        best = np.full(n, -1, dtype=np.int64)
        np.maximum.at(best, path.reshape(-1), np.repeat(rank, path.shape[1]))
        win = path[(best[path] == rank[:, None]).all(axis=1)]
        a, b = win[:, 0::2].reshape(-1), win[:, 1::2].reshape(-1)
        mate[a], mate[b] = b, a
        pairs = 1  # shorter paths may have appeared
    return mate


def graclus_matching(graph: scipy.sparse.csr_matrix, rng: np.random.Generator) -> np.ndarray:
    """The matching `coarsen` uses: `handshake_matching`, then `augment_matching`. Returns mate (n,)."""
    return augment_matching(graph, handshake_matching(graph, rng), rng)


def sequential_matching(graph: scipy.sparse.csr_matrix, rng: np.random.Generator) -> np.ndarray:
    """The thesis's matching, one node at a time (slow; the reference for tests and the benchmark).

    Visits nodes in a random order; an unmarked node takes its unmarked neighbour of largest normalised
    weight (ties: smaller index), or stays a singleton. Returns mate (n,) as `handshake_matching`."""
    n = graph.shape[0]
    graph = graph.tocsr()
    degree = np.asarray(graph.sum(axis=1)).reshape(-1)
    mate = np.arange(n, dtype=np.int64)
    marked = np.zeros(n, dtype=bool)
    for node in rng.permutation(n):
        if marked[node]:
            continue
        marked[node] = True
        lo, hi = graph.indptr[node], graph.indptr[node + 1]
        nbrs, w = graph.indices[lo:hi], graph.data[lo:hi]
        best, best_score = -1, -np.inf
        for nb, e in zip(nbrs, w):
            if marked[nb]:
                continue
            s = e / degree[node] + e / degree[nb]
            if s > best_score or (s == best_score and nb < best):
                best, best_score = int(nb), s
        if best >= 0:
            marked[best] = True
            mate[node], mate[best] = best, node
    return mate


def contract(graph: scipy.sparse.csr_matrix, mate: np.ndarray):
    """One coarsening step: clusters numbered by their smallest member.

    Returns parent (n,) int64 (the cluster of each node) and the coarse graph (m, m) csr whose weights are
    the sums of the weights between clusters, self loops dropped."""
    representative = np.minimum(np.arange(mate.size), mate)
    _, parent = np.unique(representative, return_inverse=True)
    parent = parent.reshape(-1).astype(np.int64)
    m = int(parent.max()) + 1 if parent.size else 0
    return parent, contract_to(graph, parent, m)


def contract_to(graph: scipy.sparse.csr_matrix, parent: np.ndarray, m: int) -> scipy.sparse.csr_matrix:
    """The coarse graph (m, m) csr of graph (n, n) under parent (n,): summed weights, self loops dropped."""
    coo = graph.tocoo()
    keep = parent[coo.row] != parent[coo.col]
    coarse = scipy.sparse.coo_matrix(
        (coo.data[keep], (parent[coo.row[keep]], parent[coo.col[keep]])), shape=(m, m)
    ).tocsr()
    coarse.sum_duplicates()
    return coarse


def coarsen(graph: scipy.sparse.csr_matrix, levels: int, seed: int = 0, matching=None):
    """Coarsen a symmetric graph ``levels`` times.

    Returns graphs (levels + 1 csr, graphs[0] is the input) and parents (levels arrays; parents[l] (n_l,)
    maps each node of level l to its cluster in level l + 1)."""
    graphs, parents, _ = coarsen_with_proximity(graph, None, levels, seed, matching)
    return graphs, parents


def coarsen_with_proximity(graph: scipy.sparse.csr_matrix, proximity, levels: int, seed: int = 0,
                           matching=None):
    """`coarsen` with proximity edges: after the matching on ``graph`` (real adjacency), the nodes it left
    single are matched among themselves along the proximity graph (n, n) csr, so real adjacency always wins;
    the proximity graph is coarsened with the same clusters. proximity None: exactly `coarsen` (the same
    random draws). Returns graphs, parents as `coarsen`, and proximities (levels + 1 csr, or None)."""
    matching = graclus_matching if matching is None else matching
    rng = np.random.default_rng(seed)
    graphs, parents = [graph.tocsr()], []
    proximities = None if proximity is None else [proximity.tocsr()]
    for _ in range(levels):
        mate = matching(graphs[-1], rng)
        if proximities is not None:
            single = np.flatnonzero(mate == np.arange(mate.size))
            near = proximities[-1][single][:, single]
            if near.nnz:
                mate[single] = single[matching(near, rng)]
        parent, coarse = contract(graphs[-1], mate)
        if proximities is not None:
            proximities.append(contract_to(proximities[-1], parent, coarse.shape[0]))
        parents.append(parent)
        graphs.append(coarse)
    return graphs, parents, proximities


# -- balanced binary tree --------------------------------------------------------------------------
def balanced_orders(parents: list[np.ndarray], n_coarsest: int) -> list[np.ndarray]:
    """The permuted node order of every level, fakes included.

    Returns orders (levels + 1 arrays): orders[l] (n_coarsest * 2**(levels - l),) holds the level-l node at
    each position, -1 for a fake; positions 2p and 2p+1 of level l-1 are the children of position p of
    level l (a singleton's second slot and both slots of a fake are fakes)."""
    orders = [np.arange(n_coarsest, dtype=np.int64)]
    for parent in reversed(parents):
        n_coarse = int(parent.max()) + 1 if parent.size else 0
        children = np.full((n_coarse + 1, 2), -1, dtype=np.int64)  # last row: a fake's children
        by_parent = np.argsort(parent, kind="stable")
        sorted_parent = parent[by_parent]
        second = np.r_[False, sorted_parent[1:] == sorted_parent[:-1]]
        children[sorted_parent[~second], 0] = by_parent[~second]
        children[sorted_parent[second], 1] = by_parent[second]
        orders.insert(0, children[orders[0]].reshape(-1))  # -1 picks the fake row
    return orders


# -- neighbourhoods --------------------------------------------------------------------------------
def bfs_neighbourhoods(graph: scipy.sparse.csr_matrix, n_neighbours: int) -> np.ndarray:
    """The first n_neighbours nodes of a breadth-first search from every node at once, the source excluded.

    graph (m, m) symmetric csr. Returns (m, n_neighbours) int64 node indices, -1 padding where fewer nodes
    are reachable. The order is that of a queue BFS whose adjacency lists are sorted by decreasing edge
    weight, then index: a node found at hop k+1 ranks by the rank of the first hop-k node that reaches it,
    then by the weight of that edge, then by its index."""
    graph = graph.tocsr()
    m = graph.shape[0]
    out = np.full((m, n_neighbours), -1, dtype=np.int64)
    if m == 0 or n_neighbours == 0:
        return out
    indptr = graph.indptr.astype(np.int64)
    row_of_entry = np.repeat(np.arange(m, dtype=np.int64), np.diff(indptr))
    # adjacency lists in visiting order: decreasing weight, then index; an entry's offset is its order
    indices = graph.indices.astype(np.int64)[np.lexsort((graph.indices, -graph.data, row_of_entry))]
    max_degree = int(np.diff(indptr).max()) if indices.size else 1
    slots = (n_neighbours + 1) * max_degree  # distinct (parent rank, offset) orders within one source
    count = np.zeros(m, dtype=np.int64)
    # the frontier: (source, node, rank of node in the source's BFS order); the source itself has rank 0
    f_src = np.arange(m, dtype=np.int64)
    f_node = f_src.copy()
    f_rank = np.zeros(m, dtype=np.int64)
    while f_src.size:
        rows, entry = _expand(indptr, indices, f_node)
        offsets = entry - indptr[f_node][rows]  # place in the visiting order of the adjacency list
        src, nbr = f_src[rows], indices[entry]
        visit = f_rank[rows] * max_degree + offsets  # BFS visiting order within the source
        # a source still expanding has all it has reached in its row of out (fewer than n_neighbours)
        new = (nbr != src) & (out[src] != nbr[:, None]).all(axis=1)
        src, nbr, visit = src[new], nbr[new], visit[new]
        if src.size == 0:
            break
        # first discovery of each (source, node) wins
        by_pair = np.argsort((src * m + nbr) * slots + visit)
        pair = (src * m + nbr)[by_pair]
        first = by_pair[np.r_[True, pair[1:] != pair[:-1]]]
        src, nbr, visit = src[first], nbr[first], visit[first]
        order = np.argsort(src * slots + visit)  # unique: (parent rank, offset) names one node
        src, nbr = src[order], nbr[order]
        start = np.r_[0, np.flatnonzero(src[1:] != src[:-1]) + 1]
        run = np.arange(src.size) - np.repeat(start, np.diff(np.r_[start, src.size]))
        rank = count[src] + run  # 0-based slot among the source's neighbours
        take = rank < n_neighbours
        out[src[take], rank[take]] = nbr[take]
        np.add.at(count, src[take], 1)
        full = count[src] >= n_neighbours
        f_src, f_node, f_rank = src[~full], nbr[~full], rank[~full] + 1
    return out


# -- the pyramid -----------------------------------------------------------------------------------
@dataclass(eq=False)
class Pyramid:
    """Everything the network needs about one mesh's graph.

    Attributes:
        n_faces: F, the number of real faces.
        levels: number of coarsening levels (even; stages = levels // 2).
        perm: (h,) int64, the real face at each permuted position, -1 for a fake node.
        inverse: (F,) int64, the permuted position of each real face.
        neighbours: levels // 2 arrays, stage s: (h / 4**s, n) int64 positions in stage s's order, -1 padding.
        graphs: the coarsened graphs (levels + 1 csr) and parents (levels arrays), or None when loaded
            from arrays.
        proximities: the coarsened proximity graphs (levels + 1 csr) of a mesh of several components, None
            for one component or when loaded from arrays.
    """

    n_faces: int
    levels: int
    perm: np.ndarray
    inverse: np.ndarray
    neighbours: list[np.ndarray]
    graphs: list | None = field(default=None, repr=False)
    parents: list | None = field(default=None, repr=False)
    proximities: list | None = field(default=None, repr=False)

    @property
    def h(self) -> int:
        return int(self.perm.size)

    @property
    def n_stages(self) -> int:
        return len(self.neighbours)

    @property
    def n_neighbours(self) -> int:
        return int(self.neighbours[0].shape[1]) if self.neighbours else 0

    @property
    def fake_share(self) -> float:
        """Fraction of the h nodes that are fake (wasted work for the network)."""
        return 1.0 - self.n_faces / self.h

    def permute(self, values):
        """Per-face values (F, C) (or (F,)) to permuted order (h, C), zeros at fake nodes.

        Accepts numpy arrays and torch tensors."""
        if values.shape[0] != self.n_faces:
            raise ValueError(f"expected per-face values of shape ({self.n_faces}, C), got {tuple(values.shape)}")
        if hasattr(values, "new_zeros"):  # torch: no import here, the network's tensors bring it
            import torch

            padded = torch.cat([values, values.new_zeros((1,) + tuple(values.shape[1:]))])
            return padded[torch.from_numpy(self.perm).to(values.device)]
        values = np.asarray(values)
        padded = np.concatenate([values, np.zeros((1,) + values.shape[1:], dtype=values.dtype)])
        return padded[self.perm]  # -1 takes the zero row

    def unpermute(self, values):
        """Permuted values (h, C) (or (h,)) back to per-face order (F, C); fake rows are dropped."""
        if values.shape[0] != self.h:
            raise ValueError(f"expected permuted values of shape ({self.h}, C), got {tuple(values.shape)}")
        if hasattr(values, "new_zeros"):
            import torch

            return values[torch.from_numpy(self.inverse).to(values.device)]
        return np.asarray(values)[self.inverse]

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {
            "header": np.array([PYRAMID_VERSION, self.n_faces, self.levels], dtype=np.int64),
            "perm": self.perm,
            "inverse": self.inverse,
        }
        for s, nb in enumerate(self.neighbours):
            arrays[f"neighbours_{s}"] = nb
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Pyramid:
        """Rebuild from `to_arrays` output, checking that everything fits; raises PyramidError otherwise."""
        try:
            header = np.asarray(arrays["header"], dtype=np.int64)
            version, n_faces, levels = (int(x) for x in header)
            perm = np.asarray(arrays["perm"])
            inverse = np.asarray(arrays["inverse"])
            neighbours = [np.asarray(arrays[f"neighbours_{s}"]) for s in range(levels // 2)]
        except (KeyError, ValueError, TypeError) as exc:
            raise PyramidError(f"stored pyramid arrays are incomplete ({exc})") from None
        if version != PYRAMID_VERSION:
            raise PyramidError(f"stored pyramid has version {version}, expected {PYRAMID_VERSION}")
        pyramid = cls(n_faces=n_faces, levels=levels, perm=perm, inverse=inverse, neighbours=neighbours)
        validate(pyramid)
        return pyramid


def validate(pyramid: Pyramid) -> None:
    """Raise PyramidError unless perm, inverse and neighbours are consistent."""
    f, levels, perm, inverse = pyramid.n_faces, pyramid.levels, pyramid.perm, pyramid.inverse
    if levels < 2 or levels % 2:
        raise PyramidError(f"levels must be even and >= 2, got {levels}")
    for name, arr in (("perm", perm), ("inverse", inverse)):
        if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
            raise PyramidError(f"{name} must be a 1D integer array, got {arr.dtype} {arr.shape}")
    h = perm.size
    if h == 0 or h % (2**levels) or inverse.shape != (f,):
        raise PyramidError(f"perm (h,) with h a multiple of 2**{levels} and inverse ({f},) expected, "
                           f"got {perm.shape} and {inverse.shape}")
    if (perm.min() < -1 or perm.max() >= f or np.count_nonzero(perm >= 0) != f
            or np.any(np.bincount(perm[perm >= 0], minlength=f) != 1)):
        raise PyramidError(f"perm must hold each of the {f} faces once and -1 for fakes")
    if inverse.min() < 0 or inverse.max() >= h or not np.array_equal(perm[inverse], np.arange(f)):
        raise PyramidError("inverse does not invert perm")
    if len(pyramid.neighbours) != levels // 2:
        raise PyramidError(f"expected {levels // 2} neighbour arrays, got {len(pyramid.neighbours)}")
    n = pyramid.neighbours[0].shape[1] if pyramid.neighbours[0].ndim == 2 else -1
    for s, nb in enumerate(pyramid.neighbours):
        h_s = h // 4**s
        if nb.shape != (h_s, n) or not np.issubdtype(nb.dtype, np.integer):
            raise PyramidError(f"neighbours[{s}] must be an integer array of shape ({h_s}, {n}), got {nb.shape}")
        if nb.size and (nb.min() < -1 or nb.max() >= h_s):
            raise PyramidError(f"neighbours[{s}] indexes outside [-1, {h_s})")


def build_pyramid(mesh, levels: int = DEFAULT_LEVELS, n_neighbours: int = DEFAULT_N_NEIGHBOURS,
                  seed: int = 0) -> Pyramid:
    """The pyramid of a mesh: face graph, coarsening, permutation, neighbourhoods (see the module doc).

    levels: even, >= 2 (the network pools levels // 2 times by 4). Works for any face count (h is then
    n_coarsest * 2**levels, mostly fakes for tiny meshes), several components (joined by proximity edges,
    see the module doc), non-manifold edges and isolated faces."""
    if int(levels) != levels or levels < 2 or levels % 2:
        raise PyramidError(f"levels must be an even integer >= 2, got {levels}")
    if int(n_neighbours) != n_neighbours or n_neighbours < 1:
        raise PyramidError(f"n_neighbours must be a positive integer, got {n_neighbours}")
    levels, n_neighbours = int(levels), int(n_neighbours)
    graph = face_graph(mesh)
    graphs, parents, proximities = coarsen_with_proximity(graph, proximity_graph(mesh, graph), levels, seed)
    orders = balanced_orders(parents, graphs[-1].shape[0])
    perm = orders[0]
    inverse = np.empty(mesh.n_faces, dtype=np.int64)
    real = np.flatnonzero(perm >= 0)
    inverse[perm[real]] = real
    neighbours = []
    for s in range(levels // 2):
        order = orders[2 * s]
        position = np.empty(graphs[2 * s].shape[0] + 1, dtype=np.int64)
        position[-1] = -1  # padding and fakes map to -1
        real = np.flatnonzero(order >= 0)
        position[order[real]] = real
        if proximities is None:
            nodes = bfs_neighbourhoods(graphs[2 * s], n_neighbours)  # (n_2s, n) level node ids
        else:
            augmented = bfs_neighbourhoods(_augmented(graphs[2 * s], proximities[2 * s]), n_neighbours)
            nodes = (fill_neighbourhoods(bfs_neighbourhoods(graphs[0], n_neighbours), augmented)
                     if s == 0 else augmented)
        stage = np.full((order.size, n_neighbours), -1, dtype=np.int64)
        stage[real] = position[nodes[order[real]]]
        neighbours.append(stage)
    return Pyramid(n_faces=mesh.n_faces, levels=levels, perm=perm, inverse=inverse, neighbours=neighbours,
                   graphs=graphs, parents=parents, proximities=proximities)


def mesh_pyramid(mesh, levels: int = DEFAULT_LEVELS, n_neighbours: int = DEFAULT_N_NEIGHBOURS, seed: int = 0,
                 use_cache: bool = True) -> Pyramid:
    """`build_pyramid` through the disk cache (kind "pyramid"); what the cache returns is validated and
    recomputed when it does not fit. Pyramids from the cache have graphs = parents = None."""
    key_parts = (mesh.content_hash, int(levels), int(n_neighbours), int(seed), PYRAMID_VERSION)
    if mesh.face_contacts.shape[0]:  # touching parts joined since: a key of their own, the others' entries stay
        key_parts += ("contact",)
    key = cache.make_key(*key_parts)
    if use_cache:
        stored = cache.load("pyramid", key)
        if stored is not None:
            try:
                pyramid = Pyramid.from_arrays(stored)
                if (pyramid.n_faces == mesh.n_faces and pyramid.levels == levels
                        and pyramid.n_neighbours == n_neighbours):
                    return pyramid
            except PyramidError:
                pass
    pyramid = build_pyramid(mesh, levels=levels, n_neighbours=n_neighbours, seed=seed)
    if use_cache:
        cache.save("pyramid", key, pyramid.to_arrays())
    return pyramid
