"""Repairs of a `Mesh` before segmentation: join split vertices, orient windings, place in a fixed frame, and
find and smooth vertex noise; and the surface that windings, work mesh and graph cut are decided on.

Each repair takes a `Mesh` and returns a new one (or the same object when nothing changes, so cache keys
stay), keeping triangle order and `source_face`, so per-triangle values and label files stay valid.
`sfcn_core.prepare` applies them in order: `merge_coincident_vertices`, `weld_close_vertices`,
`orient_faces` (deciding the windings on the mesh's surface), `normalise_placement`, then
`is_noisy` / `taubin_smooth` / `implicit_smooth`.
`surface_of` is the exception: its surface has other triangles (T-junction cracks closed by
`zip_t_junctions`, which splits triangles; repeated triangles, triangles with a repeated corner, debris
and parts hidden inside closed parts left out), so it maps each surface triangle to the input triangle it
lies in and each input triangle to the surface triangle it stands for; the input's triangles stay as they
are.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from .mesh import Mesh

PLACEMENT_AREA = 2.7  # total area `normalise_placement` scales to: the PSB meshes' median (0.46..12.5)
# `is_noisy`: thresholds set from the margins of the PSB meshes, as they are, decimated and with vertex noise
# (BENCHMARKS.md, "Meshes from elsewhere", where `bench/bench_robustness.py --noise-check` is described)
NOISE_CORRELATION = 0.1
NOISE_ANGLE = 8.0  # degrees
# noise several times the edge length leaves triangles facing every way, and their offsets agree again by
# chance; on the development meshes, and PSB's decimated to 600 triangles, a triangle's normal is at most a
# median 22 degrees from its corners' (`corner_normal_angle`), under 0.6% noise 54 and more
NOISE_WILD_ANGLE = 40.0  # degrees
NOISE_MIN_FACES = 1000
# `weld_close_vertices`: border vertices closer than this share of their shortest border edge are one point
WELD_SHARE = 0.01
# `zip_t_junctions`: a vertex this close to a border edge, as a fraction of the edge's length, lies on it
T_JUNCTION_TOLERANCE = 1e-3
# ... where the angles of its triangles add up to pi within this (radians) ...
T_JUNCTION_ANGLE = 0.25
# ... and is not looked for where more than this share of the sides (and 10,000) are borders: such a mesh is in
# pieces, not cracked, and the search would take seconds on a big one
T_JUNCTION_MAX_BORDER = 0.25
# `surface_of`: a part under this share of the total area is debris (specks a scan or an export leaves) ...
DEBRIS_SHARE = 1e-3
# ... while such parts add up to at most this share
DEBRIS_MAX_SHARE = 0.05
# ... and a part is enclosed (hidden inside a closed part) when this many points spread over it all are
ENCLOSED_SAMPLES = 8


def normalise_placement(mesh: Mesh) -> Mesh:
    """``mesh`` moved to its area-weighted centroid and scaled to a total area of `PLACEMENT_AREA`.

    The features are invariant to placement and scale by definition, but the decimator is not (its
    collapse thresholds are absolute squared distances, and it loses digits far from the origin), nor is
    ray casting far from the origin: a scaled or far-moved PSB mesh lost accuracy before this
    (BENCHMARKS.md, "Meshes from elsewhere"). In this frame the preparation depends on the shape and its orientation
    alone. (A turned mesh can still be decimated in another order, ties on flat regions going another way:
    another tessellation of the same shape, as a preparation variant is; the features themselves are
    invariant to rotation.) `PLACEMENT_AREA` is the PSB meshes' median, so the scale the development set
    was decimated at before this frame existed. Triangles are unchanged. Returns ``mesh`` itself when it
    is already there (to within 1e-12). The area is the surface's (`surface_of`): a double-sided file is
    placed as its one side is."""
    area = mesh.face_areas
    left_out = surface_of(mesh).left_out
    if left_out.any():
        area = np.where(left_out, 0.0, area)
    total = float(area.sum())
    if not total > 0:
        return mesh  # all triangles degenerate: nothing to measure the scale by
    centre = (area[:, None] * mesh.face_centroids).sum(axis=0) / total
    scale = np.sqrt(PLACEMENT_AREA / total)
    if abs(scale - 1.0) < 1e-12 and np.abs(centre).max() < 1e-12 * np.sqrt(PLACEMENT_AREA):
        return mesh
    return _same_triangles(mesh.with_vertices((mesh.vertices - centre) * scale), mesh)


# id(edges) -> (a weak reference to the edge array, its umbrella): the last smoothing's, for the meshes that
# share that array (its every block and check); it goes with the array
_umbrellas: dict[int, tuple] = {}


def _umbrella(mesh: Mesh, keep: bool = False) -> scipy.sparse.csr_matrix:
    """(V, V) the mean over each vertex's neighbours (rows sum to 1; a vertex on no edge has a zero row):
    `Mesh.vertex_graph`'s pattern, row-normalised. ``keep``: remember it for the meshes that share its edge
    array (`Mesh.with_vertices`: a smoothing's every block and check), in place of the last one kept; a
    clean mesh's noise check keeps none."""
    e = mesh.edges
    known = _umbrellas.get(id(e))
    if known is not None and known[0]() is e:
        return known[1]
    # built from the edge list in one step (not from vertex_graph's lengths, which it does not need)
    inner = e[e[:, 0] != e[:, 1]]
    rows, cols = np.r_[inner[:, 0], inner[:, 1]], np.r_[inner[:, 1], inner[:, 0]]
    degree = np.bincount(rows, minlength=mesh.n_vertices).astype(np.float64)
    weights = 1.0 / np.maximum(degree, 1.0)
    umbrella = scipy.sparse.csr_matrix((weights[rows], (rows, cols)), shape=(mesh.n_vertices, mesh.n_vertices))
    if keep:
        _umbrellas.clear()
        _umbrellas[id(e)] = (weakref.ref(e), umbrella)
        weakref.finalize(e, _umbrellas.pop, id(e), None)
    return umbrella


def _vertex_normals(mesh: Mesh) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals (0 on a vertex in no triangle)."""
    cross = mesh.triangles_cross
    # one sum per corner and axis: a (3F, 3) copy of the normals cost a quarter of a check on big meshes
    normals = np.stack([sum(np.bincount(mesh.faces[:, c], cross[:, k], minlength=mesh.n_vertices)
                            for c in range(3)) for k in range(3)], axis=1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]
    return normals


def offset_correlation(mesh: Mesh) -> float:
    """How much neighbouring vertices agree on the way the surface bends, in [-1, 1], for a connected mesh
    (split vertices joined, windings oriented).

    The correlation, over the vertices, of each vertex's umbrella offset along its normal (the mean of its
    neighbours minus itself) with the mean of its neighbours' offsets. A smooth surface bends the same way
    over a neighbourhood, so neighbouring offsets agree (every PSB mesh, fine or decimated, is well above
    `NOISE_CORRELATION`); independent noise on each vertex pushes a vertex and its neighbours' mean apart in
    opposite directions, so they disagree (BENCHMARKS.md, "Meshes from elsewhere"). A flat mesh, or one too
    small to tell, gives 1."""
    if mesh.n_faces < 2:
        return 1.0
    umbrella = _umbrella(mesh)
    offsets = np.einsum("ij,ij->i", umbrella @ mesh.vertices - mesh.vertices, _vertex_normals(mesh))
    used = mesh.used_vertices
    a, b = offsets[used], (umbrella @ offsets)[used]
    if a.std() == 0 or b.std() == 0:
        return 1.0
    return float(np.corrcoef(a, b)[0, 1])


def corner_normal_angle(mesh: Mesh) -> float:
    """The median angle in degrees between each triangle's normal and the mean of its corners' vertex normals
    (0 for no triangle): small on any surface, fine or coarse, since a vertex normal averages the triangles
    around it; large where noise several times the edge length turns triangles every way. Needs no face
    adjacency (unlike `median_normal_angle`), so the noise check reads it on every mesh."""
    if mesh.n_faces == 0:
        return 0.0
    vertex_normals = _vertex_normals(mesh)
    corners = vertex_normals[mesh.faces[:, 0]] + vertex_normals[mesh.faces[:, 1]] + vertex_normals[mesh.faces[:, 2]]
    cross = mesh.triangles_cross
    cosine = np.einsum("ij,ij->i", cross, corners) / np.maximum(
        np.linalg.norm(cross, axis=1) * np.linalg.norm(corners, axis=1), 1e-300)
    return float(np.degrees(np.arccos(np.clip(np.median(cosine), -1.0, 1.0))))


def median_normal_angle(mesh: Mesh) -> float:
    """The median angle in degrees between the normals of triangles that share an edge (0 for none)."""
    angles = mesh.face_adjacency_angle
    return float(np.degrees(np.median(angles))) if angles.size else 0.0


def is_noisy(mesh: Mesh) -> bool:
    """Whether the vertices carry noise (a raw scan, a jittered export): neighbouring offsets disagree
    (`offset_correlation` below `NOISE_CORRELATION`) and the surface is rough (`median_normal_angle` above
    `NOISE_ANGLE`); or, on a mesh of at least `NOISE_MIN_FACES` triangles, triangles face away from their
    corners' normals by more than `NOISE_WILD_ANGLE` (`corner_normal_angle`: noise several times the edge
    length, whose offsets no longer disagree).
    The angle alone cannot tell noise from a coarse mesh, whose neighbouring normals differ as much; the
    angle test keeps nearly flat parts, where few offsets are non-zero and the correlation is least
    reliable, out of the rule (the development meshes of lowest correlation are CAD parts and coarse
    chairs whose median angles are 0 to 5 degrees). The features read the triangles' normals: vertex noise
    took PSB shapes to another category (BENCHMARKS.md, "Meshes from elsewhere", "Vertex noise")."""
    if mesh.n_faces >= NOISE_MIN_FACES and corner_normal_angle(mesh) > NOISE_WILD_ANGLE:
        return True
    # the face adjacency's angles only where the offsets disagree: a clean big mesh builds them later, for the
    # cut, and not across the decimation's peak
    return offset_correlation(mesh) < NOISE_CORRELATION and median_normal_angle(mesh) > NOISE_ANGLE


def taubin_smooth(mesh: Mesh, steps: int, shrink: float = 0.5, inflate: float = -0.53) -> Mesh:
    """``mesh`` after ``steps`` Taubin lambda|mu steps (Taubin 1995) with the umbrella operator: each step
    moves every vertex ``shrink`` of the way to its neighbours' mean, then ``inflate`` (< 0) of the way,
    i.e. back out, so noise is removed without the shrinking of plain Laplacian smoothing. Triangles,
    ``source_face`` and ``path`` are unchanged."""
    if steps < 0 or int(steps) != steps:
        raise ValueError(f"steps must be an integer >= 0, got {steps}")
    if not steps:
        return mesh
    umbrella = _umbrella(mesh, keep=True)
    vertices = mesh.vertices.copy()
    for _ in range(int(steps)):
        vertices += shrink * (umbrella @ vertices - vertices)
        vertices += inflate * (umbrella @ vertices - vertices)
    return mesh.with_vertices(vertices)


def implicit_smooth(mesh: Mesh, time: float) -> Mesh:
    """``mesh`` after one backward-Euler step of the umbrella flow for ``time`` (>= 0, in explicit steps of
    size 1): the vertices x solving (D + time (D - A)) x = D x0, D the vertex degrees and A the vertex
    adjacency (Desbrun et al. 1999, implicit fairing), by conjugate gradients with the diagonal as the
    preconditioner. Unlike Taubin steps, whose reach grows by one edge a step, one solve smooths over about
    sqrt(time) edges, at the price of some shrinking; triangles, ``source_face`` and ``path`` are unchanged.
    Vertices on no edge stay where they are."""
    import scipy.sparse.linalg

    if not time >= 0:
        raise ValueError(f"time must be >= 0, got {time}")
    if time == 0:
        return mesh
    adjacency = (_umbrella(mesh) != 0).astype(np.float64)  # A: the umbrella's pattern
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    weight = np.where(degree > 0, degree, 1.0)  # a lone vertex's row reads x = x0
    diagonal = np.where(degree > 0, (1.0 + time) * degree, 1.0)
    system = (scipy.sparse.diags(diagonal) - time * adjacency).tocsr()
    preconditioner = scipy.sparse.diags(1.0 / diagonal)
    vertices = np.empty_like(mesh.vertices)
    for k in range(3):  # the default tolerance (relative residual 1e-5) of every SciPy the project supports
        vertices[:, k], _ = scipy.sparse.linalg.cg(system, weight * mesh.vertices[:, k], x0=mesh.vertices[:, k],
                                                   M=preconditioner, maxiter=1000)
    return mesh.with_vertices(vertices)


def _any_rows_equal(positions: np.ndarray) -> bool:
    """Whether two rows of ``positions`` (N, 3) are equal. One sort by x, then whole rows compared only
    among the rows that share an x with another (a tenth of a big scan's): a third of the time of the
    lexicographic sort that finds the groups, which most meshes (none coincide) need not pay."""
    x = positions[:, 0]
    order = np.argsort(x)
    tie = x[order[1:]] == x[order[:-1]]
    if not tie.any():
        return False
    shares = np.zeros(x.size, dtype=bool)
    shares[1:] |= tie
    shares[:-1] |= tie
    rows = positions[order[shares]]
    rows = rows[np.lexsort(rows.T[::-1])]
    return bool(np.any(np.all(rows[1:] == rows[:-1], axis=1)))


def merge_coincident_vertices(mesh: Mesh) -> Mesh:
    """``mesh`` with vertices of identical coordinates made one, so triangles that touch share edges.

    Exporters split vertices along UV seams and for flat shading, and some write triangle soups: the split
    surface falls apart into pieces whose geodesics stop at the seams (seams across a PSB shape cost it
    accuracy or its category: BENCHMARKS.md, "Meshes from elsewhere"). Triangle order and ``source_face`` are
    unchanged. Returns ``mesh`` itself when no two vertices the triangles use coincide (all 304 PSB
    meshes)."""
    used = mesh.used_vertices
    positions = mesh.vertices[used]
    if not _any_rows_equal(positions):
        return mesh
    # equal rows found by one stable lexicographic sort (a row unique, np.unique(axis=0), is several times
    # slower on big meshes); first: each group's first vertex in file order, inverse: each vertex's group
    order = np.lexsort(positions.T[::-1])
    ordered = positions[order]
    starts = np.r_[True, np.any(ordered[1:] != ordered[:-1], axis=1)]
    if starts.all():
        return mesh
    first = order[starts]  # the sort is stable: a group's first row is its lowest index
    inverse = np.empty(order.size, dtype=np.int64)
    inverse[order] = np.cumsum(starts) - 1
    # the kept vertices stay in file order (the decimator's result depends on it): a file whose seams
    # were appended as copies comes back exactly
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    remap = np.zeros(mesh.n_vertices, dtype=np.int64)
    remap[used] = rank[inverse.reshape(-1)]
    return Mesh(vertices=positions[first[order]], faces=remap[mesh.faces], source_face=mesh.source_face,
                n_source_faces=mesh.n_source_faces, path=mesh.path)


def weld_close_vertices(mesh: Mesh, share: float = WELD_SHARE) -> Mesh:
    """``mesh`` with border vertices (of edges one triangle has) that lie within ``share`` of the shortest
    border edge at either of them from another border vertex made one (the lowest index stays, where it is).

    `merge_coincident_vertices` joins copies that are equal to the bit; a seam whose two sides were
    computed or rounded apart (a CAD patch boundary tessellated twice, coordinates written with another
    precision) leaves copies a hair apart, and the surface falls apart there as if split (BENCHMARKS.md,
    "Meshes from elsewhere": eight such seams on PSB shapes). Only border vertices
    are looked at, two joined by an edge never are, and the distance is a share of the local edge length,
    so no real detail of the surface is closed. Triangle order and ``source_face`` are unchanged. Returns
    ``mesh`` itself when nothing is welded (every closed mesh)."""
    border_edge = mesh.border_edges
    if not border_edge.any():
        return mesh
    ends, lengths = mesh.edges[border_edge], mesh.edge_lengths[border_edge]
    shortest = np.full(mesh.n_vertices, np.inf)
    np.minimum.at(shortest, ends[:, 0], lengths)
    np.minimum.at(shortest, ends[:, 1], lengths)
    border = np.flatnonzero(np.isfinite(shortest))
    radius = share * shortest[border]
    points = mesh.vertices[border]
    near = cKDTree(points).query_ball_point(points, radius, workers=-1)
    counts = np.fromiter(map(len, near), dtype=np.int64, count=len(near))
    if counts.max() <= 1:  # each ball holds its own point only
        return mesh
    a = np.repeat(np.arange(border.size), counts)
    b = np.concatenate([np.asarray(ids, dtype=np.int64) for ids in near])
    keep = (a < b) & (np.linalg.norm(points[a] - points[b], axis=1) <= np.minimum(radius[a], radius[b]))
    a, b = border[a[keep]], border[b[keep]]
    n_v = mesh.n_vertices
    edge_key = np.sort(mesh.edges[:, 0] * n_v + mesh.edges[:, 1])
    key = np.minimum(a, b) * n_v + np.maximum(a, b)
    found = np.searchsorted(edge_key, key).clip(0, edge_key.size - 1)
    apart = edge_key[found] != key  # an edge's two ends are two vertices, however short it is
    a, b = a[apart], b[apart]
    if a.size == 0:
        return mesh
    _, group = scipy.sparse.csgraph.connected_components(
        scipy.sparse.coo_matrix((np.ones(a.size), (a, b)), shape=(n_v, n_v)), directed=False)
    lowest = np.full(n_v, n_v, dtype=np.int64)
    np.minimum.at(lowest, group, np.arange(n_v))
    return Mesh(vertices=mesh.vertices, faces=lowest[group][mesh.faces], source_face=mesh.source_face,
                n_source_faces=mesh.n_source_faces, path=mesh.path)


def zip_t_junctions(mesh: Mesh, tolerance: float = T_JUNCTION_TOLERANCE) -> tuple[Mesh, np.ndarray]:
    """(``mesh`` with its T-junction cracks closed, parent (F',) int64: the triangle of ``mesh`` each new
    triangle lies in).

    A T-junction is a vertex on a border edge (an edge of one triangle) of another triangle, strictly
    between its ends and within ``tolerance`` times the edge's length of it, whose own triangles' angles
    add up to pi within T_JUNCTION_ANGLE (they lie on one side of the edge; a hole's rim has more): what a
    mesh refined in parts, or stitched from parts meshed apart, has where the parts meet. The surface is
    whole there, but no edge joins the two sides, so the face graph is cut along the crack and each side is
    a part of its own, oriented, measured and decimated apart (BENCHMARKS.md, "Uneven density and
    T-junction cracks"). Each triangle with such vertices on an edge is split into a fan from the opposite
    corner through them, one edge per round (at most three rounds), with its winding.
    Returns ``mesh`` itself and the identity when there is no T-junction."""
    vertices, faces = mesh.vertices, mesh.faces
    parent = np.arange(mesh.n_faces, dtype=np.int64)
    current = mesh
    for _ in range(3):
        split = _t_junction_splits(current, tolerance)
        if split is None:
            break
        faces, kept = _fan_out(faces, *split)
        parent = parent[kept]
        current = Mesh(vertices=vertices, faces=faces, source_face=mesh.source_face[parent],
                       n_source_faces=mesh.n_source_faces, path=mesh.path)
    return current, parent


def _t_junction_splits(mesh: Mesh, tolerance: float):
    """For one border side per triangle that has T-junctions: (side (S,) int64 = 3 * triangle + corner of
    the side's start, vertex (S,) int64 on it), sorted by side and then along it; None when there are none."""
    side_edge = mesh.face_edges.reshape(-1)
    border_edge = mesh.border_edges
    if not border_edge.any():
        return None
    border_side = np.flatnonzero(border_edge[side_edge])
    if border_side.size > max(T_JUNCTION_MAX_BORDER * side_edge.size, 10_000):
        return None
    faces, vertices = mesh.faces, mesh.vertices
    # a T-junction's triangles lie on one side of the edge it is on: their angles there add up to pi, where
    # a hole's rim (a triangle or two missing) has far more; only such vertices are searched for
    on_border = mesh.border_vertices
    corner = np.flatnonzero(on_border[faces.reshape(-1)])
    at = faces.reshape(-1)[corner]
    to_next = vertices[faces[corner // 3, (corner % 3 + 1) % 3]] - vertices[at]
    to_previous = vertices[faces[corner // 3, (corner % 3 + 2) % 3]] - vertices[at]
    cosine = np.einsum("ij,ij->i", to_next, to_previous) / np.maximum(
        np.linalg.norm(to_next, axis=1) * np.linalg.norm(to_previous, axis=1), 1e-300)
    angle_sum = np.bincount(at, np.arccos(np.clip(cosine, -1.0, 1.0)), minlength=mesh.n_vertices)
    border_vertex = np.flatnonzero(on_border & (np.abs(angle_sum - np.pi) < T_JUNCTION_ANGLE))
    if border_vertex.size == 0:
        return None
    start = faces.reshape(-1)[border_side]
    end = faces[border_side // 3, (border_side % 3 + 1) % 3]
    p, q = vertices[start], vertices[end]
    length = np.linalg.norm(q - p, axis=1)
    # border vertices in the ball on each side as its diameter: the only ones that can lie on it
    near = cKDTree(vertices[border_vertex]).query_ball_point((p + q) / 2, length / 2 * (1 + 1e-9), workers=-1)
    counts = np.fromiter(map(len, near), dtype=np.int64, count=len(near))
    if counts.sum() == 0:
        return None
    which = np.repeat(np.arange(border_side.size), counts)
    vertex = border_vertex[np.concatenate([np.asarray(ids, dtype=np.int64) for ids in near if ids])]
    along = q[which] - p[which]
    t = np.einsum("ij,ij->i", vertices[vertex] - p[which], along) / np.maximum(length[which] ** 2, 1e-300)
    off = np.linalg.norm(vertices[vertex] - p[which] - t[:, None] * along, axis=1)
    opposite = faces[border_side // 3, (border_side % 3 + 2) % 3]
    # the side's own far corner is never split onto it (a flat triangle would fan into repeated corners)
    on = (vertex != start[which]) & (vertex != end[which]) & (vertex != opposite[which]) & (t > 1e-9) & (t < 1 - 1e-9)
    on &= off <= tolerance * length[which]
    if not on.any():
        return None
    side, vertex, t = border_side[which[on]], vertex[on], t[on]
    # one side per triangle a round (the lowest): the fan of a second side would need the first's children
    lowest = np.full(mesh.n_faces, np.iinfo(np.int64).max)
    np.minimum.at(lowest, side // 3, side)
    first = side == lowest[side // 3]
    side, vertex, t = side[first], vertex[first], t[first]
    order = np.lexsort((t, side))
    return side[order], vertex[order]


def _fan_out(faces: np.ndarray, side: np.ndarray, vertex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``faces`` (F, 3) with each triangle of ``side`` (`_t_junction_splits`) replaced, in place, by the fan
    from its opposite corner through the side's vertices: (faces (F', 3), parent (F',) int64)."""
    n_faces = faces.shape[0]
    triangle = side // 3
    n_on = np.bincount(triangle, minlength=n_faces)
    n_children = n_on + 1
    parent = np.repeat(np.arange(n_faces, dtype=np.int64), n_children)
    out = faces[parent]
    split = np.flatnonzero(n_on)
    corner = side[np.r_[0, np.cumsum(n_on[split])[:-1]]] % 3  # the side's start corner, per split triangle
    a = faces[split, corner]
    b = faces[split, (corner + 1) % 3]
    c = faces[split, (corner + 2) % 3]
    # the chain a, v1, ..., vk, b along the side; child i is (chain[i], chain[i + 1], c), wound as (a, b, c)
    chain_length = n_on[split] + 2
    chain_start = np.r_[0, np.cumsum(chain_length)[:-1]]
    chain = np.empty(chain_length.sum(), dtype=np.int64)
    inner = np.ones(chain.size, dtype=bool)
    inner[chain_start] = inner[chain_start + chain_length - 1] = False
    chain[chain_start], chain[chain_start + chain_length - 1] = a, b
    chain[inner] = vertex
    owner = np.repeat(np.arange(split.size), chain_length - 1)
    step = np.arange(owner.size) - np.repeat(np.r_[0, np.cumsum(chain_length - 1)[:-1]], chain_length - 1)
    at = chain_start[owner] + step
    first_child = np.r_[0, np.cumsum(n_children)[:-1]]
    out[first_child[split][owner] + step] = np.stack([chain[at], chain[at + 1], c[owner]], axis=1)
    return out, parent


@dataclass(frozen=True, eq=False)
class Surface:
    """The surface a mesh's windings, work mesh and graph cut are decided on (`surface_of`).

    mesh: the surface (F_s triangles); parent: (F_s,) int64 the input triangle each surface triangle lies in;
    stands_for: (F,) int64 the surface triangle each input triangle takes its winding, work triangle and
    label from; why_left_out: (F,) int8 0 for the input triangles on the surface, else why they are not
    (`REPEAT`, `REPEATED_CORNER`, `DEBRIS`, `ENCLOSED`)."""

    mesh: Mesh
    parent: np.ndarray
    stands_for: np.ndarray
    why_left_out: np.ndarray

    @property
    def left_out(self) -> np.ndarray:
        """(F,) bool the input triangles that are no part of the surface."""
        return self.why_left_out > 0


REPEAT, REPEATED_CORNER, DEBRIS, ENCLOSED = 1, 2, 3, 4  # `Surface.why_left_out`


# Mesh objects do not change, so each one's surface is kept while it lives (weakly): the preparation and the
# graph cut of one mesh ask for it in turn
_surfaces: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
# ... and what `_left_out` found, which a mesh shares with the one it was wound or placed from
# (`_same_triangles`): the search for hidden parts is then made once per preparation, not three times
_left_outs: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _same_triangles(result: Mesh, source: Mesh) -> Mesh:
    """``result``, noted to leave out what ``source`` leaves out: it has the same triangles (corner sets) on
    vertices moved by a similarity, or only other windings (ray parity, areas and contacts are the same)."""
    found = _left_outs.get(source)
    if found is not None and result is not source:
        _left_outs[result] = found
    return result


def surface_of(mesh: Mesh) -> Surface:
    """``mesh``'s surface: its T-junction cracks zipped (`zip_t_junctions`), and without the triangles that
    are no surface of their own, which files from the wild carry and which took PSB shapes to another
    category (BENCHMARKS.md, "Triangles that are no surface"):
    - a repeat: a triangle on the same three corners as an earlier one, in either winding (a double-sided
      export, a face written twice); it stands for the earlier one;
    - a triangle with a repeated corner (no area, an edge written as a triangle);
    - debris: a vertex-connected part under DEBRIS_SHARE of the total area that touches no other part
      (`Mesh.vertex_contacts`), where all parts under DEBRIS_SHARE add up to at most DEBRIS_MAX_SHARE
      (beyond that the small parts are the shape);
    - an enclosed part: a vertex-connected part inside a closed part (one with no border edge), so hidden
      by it (a hollowed model's inner wall, eyes or teeth modelled inside a head): ENCLOSED_SAMPLES corners
      spread over it all lie inside (`_enclosed_parts`).
    The last three stand for the surface triangle with the nearest centroid. ``Surface.mesh`` is ``mesh``
    itself, with the identity maps, when it has none of these (every mesh of the development data).
    Kept per Mesh object while it lives."""
    known = _surfaces.get(mesh)
    if known is not None:
        return known
    found = _left_outs.get(mesh)
    if found is None:
        found = _left_outs[mesh] = _left_out(mesh)
    why, repeated = found[0].copy(), found[1]
    if why.all():  # nothing would be left: the triangles are all the surface there is
        why[:], repeated = 0, repeated[:0]
    left_out = why > 0
    kept = np.flatnonzero(~left_out)
    if kept.size == mesh.n_faces:
        trimmed = mesh
    else:
        used, faces = np.unique(mesh.faces[kept].reshape(-1), return_inverse=True)
        trimmed = Mesh(vertices=mesh.vertices[used], faces=faces.reshape(-1, 3).astype(np.int64),
                       source_face=mesh.source_face[kept], n_source_faces=mesh.n_source_faces, path=mesh.path)
    zipped, piece_parent = zip_t_junctions(trimmed)
    parent = kept[piece_parent]
    stands_for = np.zeros(mesh.n_faces, dtype=np.int64)
    stands_for[kept] = np.searchsorted(piece_parent, np.arange(kept.size))  # a triangle's first piece
    others = left_out.copy()
    others[repeated[:, 0]] = False
    if others.any():
        _, nearest = cKDTree(zipped.face_centroids).query(mesh.face_centroids[others], workers=-1)
        stands_for[others] = nearest
    stands_for[repeated[:, 0]] = stands_for[repeated[:, 1]]  # after: the earlier one may be debris
    surface = Surface(mesh=zipped, parent=parent, stands_for=stands_for, why_left_out=why)
    # the value never holds its own key (that would keep the mesh alive): a mesh that is its own surface is
    # not kept, and finding that again is what it costs
    if zipped is not mesh:
        _surfaces[mesh] = surface
    return surface


def _left_out(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """((F,) int8 why each triangle is left out of the surface (`Surface.why_left_out`), repeated (R, 2)
    int64: each repeat with the earlier triangle it repeats)."""
    faces = mesh.faces
    left_out = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    why = np.where(left_out, REPEATED_CORNER, 0).astype(np.int8)
    repeated = np.zeros((0, 2), dtype=np.int64)
    # a repeat puts a third triangle on an edge, unless the pair is all its part has (left as it is)
    if np.bincount(mesh.face_edges.reshape(-1)).max(initial=0) > 2:
        corners = np.sort(faces, axis=1)
        n = max(mesh.n_vertices, 1)
        if float(n) ** 3 < 2.0 ** 62:
            _, first, group = np.unique((corners[:, 0] * n + corners[:, 1]) * n + corners[:, 2],
                                        return_index=True, return_inverse=True)
        else:
            _, first, group = np.unique(corners, axis=0, return_index=True, return_inverse=True)
        earlier = first[group.reshape(-1)]
        repeat = np.flatnonzero((earlier != np.arange(faces.shape[0])) & ~left_out)
        repeated = np.stack([repeat, earlier[repeat]], axis=1).astype(np.int64)
        left_out[repeat] = True
        why[repeat] = REPEAT
    n_parts, vertex_part = mesh.vertex_parts
    if n_parts > 1:
        part = vertex_part[faces[:, 0]]
        area = np.bincount(part, mesh.face_areas, minlength=vertex_part.max() + 1)
        small = area < DEBRIS_SHARE * mesh.total_area
        if small.any() and area[small].sum() <= DEBRIS_MAX_SHARE * mesh.total_area:
            small[vertex_part[mesh.vertex_contacts[0].reshape(-1)]] = False  # parts that touch are parts
            why[small[part]] = DEBRIS
        enclosed = _enclosed_parts(mesh, vertex_part, why == 0)
        why[enclosed[part] & (why == 0)] = ENCLOSED
    return why, repeated


def orient_faces(mesh: Mesh) -> Mesh:
    """``mesh`` with every triangle wound like its neighbours and every closed part's normals outward.

    The features (shape context angles and spin images are taken about the face normal) and the graph
    cut's convex/concave test read the winding, and files from the wild often mix windings or come inside
    out (clockwise OBJ and STL exports), which took PSB shapes to another category (BENCHMARKS.md, "Meshes
    from elsewhere"). A patch
    is a set of triangles joined through manifold edges (edges of exactly two triangles; a non-manifold
    edge never decides). Within a patch the winding of its lowest-numbered triangle spreads (two
    triangles that run along their shared edge in the same direction disagree); then a patch whose
    volume about its own centroid is negative is flipped whole (exact for a closed patch, the sign of
    "normals point away from the middle" for an open one). A patch that cannot be oriented (a Moebius
    strip) keeps the winding it has. Triangle order and the vertices are unchanged, so per-triangle
    values stay valid; a flipped triangle (a, b, c) becomes (c, b, a), so a file written reversed comes
    back exactly. The windings are decided on the mesh's surface (`surface_of`): its T-junction cracks
    closed, so the two sides of a crack are one patch, and without repeated triangles, which would make
    every edge of a double-sided export non-manifold. A triangle left out of the surface keeps its winding,
    except a repeat, which is wound as the triangle it repeats.

    Returns ``mesh`` itself when no triangle changes (a consistent, outward mesh keeps its cache keys)."""
    surface = surface_of(mesh)
    flip = _windings_to_flip(surface.mesh)
    if surface.mesh is not mesh:
        # a triangle's pieces keep its winding, so its first piece's answer is its own
        flip = flip[surface.stands_for]
        flip[surface.left_out] = False
        faces = mesh.faces
        repeat = np.flatnonzero(surface.why_left_out == REPEAT)
        earlier = surface.parent[surface.stands_for[repeat]]  # the triangle it repeats (its first piece's)
        # wound alike when the repeat's second corner follows its first in the earlier triangle too
        at = np.argmax(faces[earlier] == faces[repeat, :1], axis=1)
        alike = faces[earlier, (at + 1) % 3] == faces[repeat, 1]
        flip[repeat] = flip[earlier] ^ ~alike
    if not flip.any():
        return mesh
    new_faces = mesh.faces.copy()
    new_faces[flip] = mesh.faces[flip][:, ::-1]
    return _same_triangles(Mesh(vertices=mesh.vertices, faces=new_faces, source_face=mesh.source_face,
                                n_source_faces=mesh.n_source_faces, path=mesh.path), mesh)


def _windings_to_flip(mesh: Mesh) -> np.ndarray:
    """(F,) bool: the triangles `orient_faces` reverses."""
    faces = mesh.faces
    n = mesh.n_faces
    side_edge = mesh.face_edges.reshape(-1)  # (3F,) the edge of each directed side ab, bc, ca
    on_edge = np.bincount(side_edge, minlength=mesh.edges.shape[0])
    # the two sides of each manifold edge, in edge order, the lower side id first: the least and the
    # greatest side id on each edge (no sort)
    side = np.arange(side_edge.size, dtype=np.int64)
    first = np.full(on_edge.size, side_edge.size, dtype=np.int64)
    np.minimum.at(first, side_edge, side)
    last = np.full(on_edge.size, -1, dtype=np.int64)
    np.maximum.at(last, side_edge, side)
    manifold = np.flatnonzero(on_edge == 2)
    s0, s1 = first[manifold], last[manifold]
    f, g = s0 // 3, s1 // 3
    # side 3t + k starts at corner k of triangle t: two sides that start at the same vertex run the same way
    same_direction = faces.reshape(-1)[s0] == faces.reshape(-1)[s1]  # (M,) one of f, g is flipped
    keep = f != g
    f, g, same_direction = f[keep], g[keep], same_direction[keep]
    # orientation is decided per patch: triangles joined through manifold edges
    n_comp, component = scipy.sparse.csgraph.connected_components(
        scipy.sparse.coo_matrix((np.ones(f.size), (f, g)), shape=(n, n)), directed=False)
    flip = np.zeros(n, dtype=bool)
    orientable = np.ones(n_comp, dtype=bool)
    if same_direction.any():  # else every patch is wound consistently already (and so orientable)
        # two nodes per triangle (t: as wound, t + F: flipped); a consistent pair joins (f, g) and (f', g'),
        # an inconsistent one (f, g') and (f', g)
        a = np.r_[f, f + n]
        b = np.r_[np.where(same_direction, g + n, g), np.where(same_direction, g, g + n)]
        graph = scipy.sparse.coo_matrix((np.ones(a.size), (a, b)), shape=(2 * n, 2 * n))
        _, node_label = scipy.sparse.csgraph.connected_components(graph, directed=False)
        root = np.full(n_comp, n, dtype=np.int64)
        np.minimum.at(root, component, np.arange(n))
        root_label = node_label[root[component]]  # (F,) the class of each triangle's patch root, as wound
        flip = node_label[n:] == root_label
        orientable[component[node_label[:n] == node_label[n:]]] = False
        flip &= orientable[component]

    area = mesh.face_areas
    patch_area = np.bincount(component, area, minlength=n_comp)
    weighted = area[:, None] * mesh.face_centroids
    centre = np.stack([np.bincount(component, weighted[:, k], minlength=n_comp) for k in range(3)], axis=1)
    centre /= np.maximum(patch_area, 1e-300)[:, None]
    # six times the signed volume of the tetrahedron (centre, a, b, c): (a - centre) . ((b - a) x (c - a)),
    # the cross product the areas were computed from
    # one patch (the usual mesh): its centre broadcast, not gathered for every triangle
    rel = mesh.vertices[faces[:, 0]] - (centre[0] if n_comp == 1 else centre[component])
    signed = np.einsum("ij,ij->i", rel, mesh.triangles_cross)
    signed[flip] *= -1.0
    volume = np.bincount(component, signed, minlength=n_comp)
    # a flat patch has no inside: rounding must not flip it
    inside_out = orientable & (volume < -1e-9 * patch_area ** 1.5)
    flip ^= inside_out[component]
    return flip


# `_crossings_odd`: rays in no axis's or diagonal's direction, so that a modelled shape's straight rows of
# edges and vertices are not met edge-on
_RAY_DIRECTIONS = np.array([[0.2673, 0.5345, 0.8018], [-0.7071, 0.1414, 0.6928], [0.4851, -0.8489, 0.2102]])
_RAY_DIRECTIONS /= np.linalg.norm(_RAY_DIRECTIONS, axis=1, keepdims=True)
# `_ray_candidates`: up to this many points are tried against every triangle, more are binned on a grid ...
_FEW_POINTS = 64
# ... where a triangle whose box spans more cells is tried against every point instead
_WIDE_CELLS = 64
_PAIRS_PER_CHUNK = 2_000_000


def _enclosed_parts(mesh: Mesh, vertex_part: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """(P,) bool the parts (vertex_part  # (V,) `Mesh.vertex_parts` ids) whose ``kept`` (F,) bool triangles
    lie inside the kept triangles of another, closed part: ENCLOSED_SAMPLES of their triangles' corners,
    spread over the part (every corner of a part of one triangle), all inside by ray parity (`_inside`),
    which needs no windings (the windings are decided after this, on the surface). Only closed parts of at
    least DEBRIS_SHARE of the area enclose, and only parts inside their bounding box are tried."""
    n_parts = int(vertex_part.max()) + 1
    enclosed = np.zeros(n_parts, dtype=bool)
    part = vertex_part[mesh.faces[:, 0]]
    faces_kept = np.flatnonzero(kept)
    part_kept = part[faces_kept]
    present = np.bincount(part_kept, minlength=n_parts) > 0
    if present.sum() < 2:
        return enclosed
    border = np.bincount(mesh.face_edges[faces_kept].reshape(-1), minlength=mesh.edges.shape[0]) == 1
    open_part = np.zeros(n_parts, dtype=bool)
    open_part[vertex_part[mesh.edges[border, 0]]] = True
    area = np.bincount(part_kept, mesh.face_areas[faces_kept], minlength=n_parts)
    enclosers = np.flatnonzero(present & ~open_part & (area >= DEBRIS_SHARE * area.sum()))
    if enclosers.size == 0:
        return enclosed
    order = np.argsort(part_kept, kind="stable")
    by_part = faces_kept[order]  # the kept triangles, part after part
    start = np.searchsorted(part_kept[order], np.arange(n_parts + 1))
    corners = mesh.vertices[mesh.faces[by_part]]  # (K, 3, 3)
    has = np.flatnonzero(present)
    low = np.full((n_parts, 3), np.inf)
    high = np.full((n_parts, 3), -np.inf)
    low[has] = np.minimum.reduceat(corners.min(axis=1), start[has], axis=0)
    high[has] = np.maximum.reduceat(corners.max(axis=1), start[has], axis=0)
    points = corners.reshape(-1, 3)  # the corners of the kept triangles, part after part
    step = np.linspace(0.0, 1.0, ENCLOSED_SAMPLES, endpoint=False)
    for q in enclosers[np.argsort(-area[enclosers])]:
        # strictly inside q's box, so never q itself
        tried = np.flatnonzero(present & ~enclosed & np.all(low > low[q], axis=1) & np.all(high < high[q], axis=1))
        if tried.size == 0:
            continue
        triangles = corners[start[q]:start[q + 1]]
        count = 3 * (start[tried + 1] - start[tried])
        at = 3 * start[tried][:, None] + (step[None, :] * count[:, None]).astype(np.int64)  # (T, S)
        inside = _inside(points[at.reshape(-1)], triangles).reshape(at.shape)
        enclosed[tried[inside.all(axis=1)]] = True
    return enclosed


def _inside(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """points  # (N, 3), triangles  # (T, 3, 3) of a closed surface  ->  (N,) bool inside it: a ray from the
    point crosses the surface an odd number of times, for most of the three `_RAY_DIRECTIONS` (a ray that
    grazes an edge may count a crossing twice or not at all)."""
    votes = np.zeros(points.shape[0], dtype=np.int64)
    for direction in _RAY_DIRECTIONS:
        votes += _crossings_odd(points, triangles, direction)
    return votes >= 2


def _crossings_odd(points: np.ndarray, triangles: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(N,) bool: the ray from each of points  # (N, 3) along direction  # (3,) crosses an odd number of
    triangles  # (T, 3, 3)."""
    across = np.cross(direction, [1.0, 0.0, 0.0] if abs(direction[0]) < 0.9 else [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    frame = np.stack([across, np.cross(direction, across), direction], axis=1)  # (3, 3) u, w, depth
    tri = triangles @ frame  # (T, 3 corners, 3 coordinates)
    point = points @ frame
    low, high = tri.min(axis=1), tri.max(axis=1)
    odd = np.zeros(points.shape[0], dtype=bool)
    for begin, end, which, t in _ray_candidates(point, low, high):
        q = point[which]
        near = ((low[t, 0] <= q[:, 0]) & (high[t, 0] >= q[:, 0]) & (low[t, 1] <= q[:, 1]) & (high[t, 1] >= q[:, 1])
                & (high[t, 2] > q[:, 2]))
        which, t, q = which[near], t[near], q[near]
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        opposite_c, opposite_a, opposite_b = _signed(a, b, q), _signed(b, c, q), _signed(c, a, q)
        twice_area = opposite_a + opposite_b + opposite_c
        within = (((opposite_a >= 0) & (opposite_b >= 0) & (opposite_c >= 0))
                  | ((opposite_a <= 0) & (opposite_b <= 0) & (opposite_c <= 0))) & (twice_area != 0)
        depth = (opposite_a * a[:, 2] + opposite_b * b[:, 2] + opposite_c * c[:, 2]) / np.where(
            twice_area != 0, twice_area, 1.0)
        hit = within & (depth > q[:, 2])
        odd[begin:end] = np.bincount(which[hit] - begin, minlength=end - begin) % 2 == 1
    return odd


def _signed(start: np.ndarray, end: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(M,) twice the signed area of each (start, end, point) in the plane of their first two coordinates."""
    return ((end[:, 0] - start[:, 0]) * (point[:, 1] - start[:, 1])
            - (end[:, 1] - start[:, 1]) * (point[:, 0] - start[:, 0]))


def _ray_candidates(point: np.ndarray, low: np.ndarray, high: np.ndarray):
    """Chunks (begin, end, which, t) of the (point, triangle) pairs that a ray along the third axis from each
    of point  # (N, 3) can meet: a superset of those whose box (low, high  # (T, 3)) holds the point in the
    first two coordinates, a few million pairs at a time, for the points begin:end.

    Few points are tried against every triangle's box; many are each paired with the triangles binned into their
    cell of a grid of about T cells over the boxes (and with the few triangles that span too many cells to
    bin), which costs a sort of the triangles but not N x T."""
    n, n_triangles = point.shape[0], low.shape[0]
    if n <= _FEW_POINTS:
        step = max(1, _PAIRS_PER_CHUNK // max(n_triangles, 1))
        for begin in range(0, n, step):
            end = min(n, begin + step)
            p = point[begin:end, None]
            which, t = np.nonzero((low[None, :, 0] <= p[..., 0]) & (high[None, :, 0] >= p[..., 0])
                                  & (low[None, :, 1] <= p[..., 1]) & (high[None, :, 1] >= p[..., 1]))
            yield begin, end, which + begin, t
        return
    side = max(1, int(np.sqrt(n_triangles)))
    origin = low[:, :2].min(axis=0)
    cell_size = np.maximum((high[:, :2].max(axis=0) - origin) / side, 1e-300)
    first = np.clip(((low[:, :2] - origin) // cell_size).astype(np.int64), 0, side - 1)
    span = np.clip(((high[:, :2] - origin) // cell_size).astype(np.int64), 0, side - 1) - first + 1
    n_cells = span[:, 0] * span[:, 1]
    wide = n_cells > _WIDE_CELLS
    binned = np.flatnonzero(~wide)
    owner = np.repeat(binned, n_cells[binned])
    k = np.arange(owner.size) - np.repeat(np.cumsum(n_cells[binned]) - n_cells[binned], n_cells[binned])
    cell = (first[owner, 0] + k % span[owner, 0]) * side + first[owner, 1] + k // span[owner, 0]
    order = np.argsort(cell)
    in_cell = owner[order]
    cell_start = np.searchsorted(cell[order], np.arange(side * side + 1))
    wide = np.flatnonzero(wide)
    at = ((point[:, :2] - origin) // cell_size).astype(np.int64)
    on_grid = np.all((at >= 0) & (at < side), axis=1)
    point_cell = np.where(on_grid, at[:, 0] * side + at[:, 1], 0)
    count = np.where(on_grid, cell_start[point_cell + 1] - cell_start[point_cell], 0)
    total = np.cumsum(count + wide.size)  # (N,) the pairs of the points up to each
    begin = 0
    while begin < n:
        done = total[begin - 1] if begin else 0
        end = min(n, max(begin + 1, int(np.searchsorted(total, done + _PAIRS_PER_CHUNK, side="right"))))
        c = count[begin:end]
        which = np.repeat(np.arange(begin, end), c)
        offset = np.repeat(cell_start[point_cell[begin:end]] - np.cumsum(c) + c, c)
        t = in_cell[offset + np.arange(which.size)]
        if wide.size:
            which = np.r_[which, np.repeat(np.arange(begin, end), wide.size)]
            t = np.r_[t, np.tile(wide, end - begin)]
        yield begin, end, which, t
        begin = end
