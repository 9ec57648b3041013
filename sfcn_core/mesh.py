"""Triangle meshes: any common file format loaded into one value with its derived geometry.

A `Mesh` holds the triangles the rest of the library works on. Derived quantities (normals, areas,
adjacency, dihedral angles, components) are computed lazily, once, and cached on the value, as trimesh does.

Correspondence with the user's file is kept in `source_face`: triangle ``t`` comes from face
``source_face[t]`` of the file (polygons are fan-triangulated, so several triangles can share a source
face). Labels are written back per source face with `Mesh.to_source_faces`.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl", ".glb", ".gltf")
PLACEMENT_AREA = 2.7  # total area `normalise_placement` scales to: the PSB meshes' median (0.46..12.5)
# `is_noisy`: the 304 PSB meshes, and each decimated to 1,500 triangles, have offset correlations 0.20..1.0
# and median angles up to 15.9 and 31.5 degrees; with Gaussian vertex noise of 0.3% of the diagonal, 298 of
# the 304 fall below both thresholds (BENCHMARKS.md, "Meshes from elsewhere")
NOISE_CORRELATION = 0.1
NOISE_ANGLE = 15.0  # degrees


class MeshError(ValueError):
    """The one error for a mesh that cannot be read or used; the message names the file and the problem."""


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Attributes:
        vertices: (V, 3) float64 positions.
        faces: (F, 3) int64 vertex indices, one row per triangle.
        source_face: (F,) int64, the face of the file each triangle comes from.
        n_source_faces: number of faces in the file.
        path: the file it was read from, or None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    source_face: np.ndarray
    n_source_faces: int
    path: str | None = None

    # -- sizes ---------------------------------------------------------------------------------
    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def name(self) -> str:
        return Path(self.path).name if self.path else "<array mesh>"

    # -- per-face geometry -------------------------------------------------------------------
    @cached_property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) corner positions."""
        return self.vertices[self.faces]

    @cached_property
    def _face_cross(self) -> np.ndarray:
        tri = self.triangles
        return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(F,) triangle areas; zero for degenerate triangles."""
        return 0.5 * np.linalg.norm(self._face_cross, axis=1)

    @cached_property
    def vertex_areas(self) -> np.ndarray:
        """(V,) a third of the area of each vertex's triangles, the lumped mass (0 for vertices in no triangle)."""
        return np.bincount(self.faces.reshape(-1), np.repeat(self.face_areas / 3.0, 3), minlength=self.n_vertices)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit normals. A degenerate triangle borrows the normal of an adjacent triangle that has
        one (so features and dihedral angles stay finite), or +z where none does."""
        cross = self._face_cross
        norm = np.linalg.norm(cross, axis=1)
        scale = np.abs(self.vertices).max() if self.n_vertices else 1.0
        good = norm > 1e-12 * max(scale, 1e-300) ** 2
        normals = np.zeros_like(cross)
        normals[good] = cross[good] / norm[good, None]
        if not good.all():
            normals[~good] = (0.0, 0.0, 1.0)
            pairs = self._edge_face_pairs[0]
            for _ in range(8):  # spread good normals into degenerate regions, a few rings deep
                bad = ~good
                take = bad[pairs[:, 0]] & good[pairs[:, 1]]
                take_r = bad[pairs[:, 1]] & good[pairs[:, 0]]
                dst = np.concatenate([pairs[take, 0], pairs[take_r, 1]])
                src = np.concatenate([pairs[take, 1], pairs[take_r, 0]])
                if dst.size == 0:
                    break
                normals[dst] = normals[src]
                good = good.copy()
                good[dst] = True
        return normals

    @cached_property
    def face_centroids(self) -> np.ndarray:
        """(F, 3) triangle centroids."""
        return self.triangles.mean(axis=1)

    @property
    def total_area(self) -> float:
        return float(self.face_areas.sum())

    # -- edges -------------------------------------------------------------------------------
    @cached_property
    def _face_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique undirected edges (E, 2) and, for each of the 3F face sides, its edge id (3F,)."""
        sides = self.faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
        sides = np.sort(sides, axis=1)
        edges, side_edge = np.unique(sides, axis=0, return_inverse=True)
        return edges.astype(np.int64), side_edge.reshape(-1).astype(np.int64)

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique undirected vertex pairs."""
        return self._face_edges[0]

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(E,) float64 lengths of `edges`."""
        e = self.edges
        return np.linalg.norm(self.vertices[e[:, 0]] - self.vertices[e[:, 1]], axis=1)

    @cached_property
    def vertex_graph(self) -> scipy.sparse.csr_matrix:
        """(V, V) symmetric sparse matrix of edge lengths, for geodesic distances."""
        e, w = self.edges, self.edge_lengths
        keep = e[:, 0] != e[:, 1]
        e, w = e[keep], np.maximum(w[keep], 1e-12)  # zero-length edges still connect
        n = self.n_vertices
        g = scipy.sparse.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
        return g.tocsr()

    # -- face adjacency ----------------------------------------------------------------------
    @cached_property
    def _edge_face_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """Pairs of faces that share an edge (A, 2) with a < b, and the shared edge's id (A,).

        An edge on k faces gives all k(k-1)/2 pairs, so non-manifold edges connect every face on them."""
        _, side_edge = self._face_edges
        side_face = np.repeat(np.arange(self.n_faces, dtype=np.int64), 3)
        order = np.argsort(side_edge, kind="stable")
        sorted_edge = side_edge[order]
        starts = np.flatnonzero(np.r_[True, sorted_edge[1:] != sorted_edge[:-1]])
        counts = np.diff(np.r_[starts, sorted_edge.size])
        pair_list, edge_list = [], []
        for c in np.unique(counts[counts >= 2]):  # a few distinct sizes: 2, rarely 3 or more
            group_starts = starts[counts == c]
            i, j = np.triu_indices(int(c), 1)
            a = side_face[order[group_starts[:, None] + i[None, :]]].reshape(-1)
            b = side_face[order[group_starts[:, None] + j[None, :]]].reshape(-1)
            pair_list.append(np.stack([a, b], axis=1))
            edge_list.append(np.repeat(sorted_edge[group_starts], i.size))
        if not pair_list:
            return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
        pairs = np.concatenate(pair_list)
        pair_edge = np.concatenate(edge_list)
        pairs = np.sort(pairs, axis=1)
        keep = pairs[:, 0] != pairs[:, 1]  # a triangle with a repeated edge does not neighbour itself
        pairs, pair_edge = pairs[keep], pair_edge[keep]
        # duplicate triangles share several edges: keep one pair, with its longest shared edge
        lengths = self.edge_lengths[pair_edge]
        order = np.lexsort((-lengths, pairs[:, 1], pairs[:, 0]))
        pairs, pair_edge = pairs[order], pair_edge[order]
        first = np.r_[True, np.any(pairs[1:] != pairs[:-1], axis=1)]
        return pairs[first], pair_edge[first]

    @property
    def face_adjacency(self) -> np.ndarray:
        """(A, 2) int64 pairs of faces (a < b) that share an edge."""
        return self._edge_face_pairs[0]

    @property
    def face_adjacency_edges(self) -> np.ndarray:
        """(A, 2) int64 the vertex pair of the shared edge."""
        return self.edges[self._edge_face_pairs[1]]

    @cached_property
    def face_adjacency_edge_length(self) -> np.ndarray:
        """(A,) float64 length of the shared edge."""
        return self.edge_lengths[self._edge_face_pairs[1]]

    @cached_property
    def face_adjacency_angle(self) -> np.ndarray:
        """(A,) float64 angle theta in [0, pi] between the two face normals: 0 on a flat surface, so the
        dihedral angle is pi - theta."""
        n = self.face_normals
        a, b = self.face_adjacency.T
        cos = np.einsum("ij,ij->i", n[a], n[b])
        return np.arccos(np.clip(cos, -1.0, 1.0))

    @cached_property
    def face_adjacency_convex(self) -> np.ndarray:
        """(A,) bool, True where the crease between the two faces is convex (a ridge), False where concave
        (a valley, where parts usually meet) or flat."""
        a, b = self.face_adjacency.T
        edge = self.face_adjacency_edges
        opposite = self.faces[b].sum(axis=1) - edge.sum(axis=1)
        opposite = np.clip(opposite, 0, self.n_vertices - 1)
        offset = self.vertices[opposite] - self.vertices[edge[:, 0]]
        return np.einsum("ij,ij->i", self.face_normals[a], offset) < 0

    @cached_property
    def face_adjacency_matrix(self) -> scipy.sparse.csr_matrix:
        """(F, F) symmetric 0/1 sparse matrix of face adjacency."""
        a, b = self.face_adjacency.T
        n = self.n_faces
        ones = np.ones(2 * a.size, dtype=np.float64)
        return scipy.sparse.coo_matrix((ones, (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()

    @cached_property
    def _components(self) -> tuple[int, np.ndarray]:
        n, labels = scipy.sparse.csgraph.connected_components(self.face_adjacency_matrix, directed=False)
        return int(n), labels.astype(np.int64)

    @property
    def n_components(self) -> int:
        """Number of edge-connected components of faces."""
        return self._components[0]

    @property
    def face_components(self) -> np.ndarray:
        """(F,) int64 component id of each face."""
        return self._components[1]

    # -- identity and correspondence ----------------------------------------------------------
    @cached_property
    def content_hash(self) -> str:
        """Hex digest of the geometry, for caches: equal meshes give equal hashes whatever their path."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.vertices, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(self.faces, dtype="<i8").tobytes())
        return h.hexdigest()[:32]

    def to_source_faces(self, per_triangle: np.ndarray) -> np.ndarray:
        """Per-triangle values (F, ...) to one value per file face (n_source_faces, ...): the value of the
        first triangle of each polygon (a polygon's triangles share labels in practice)."""
        per_triangle = np.asarray(per_triangle)
        if per_triangle.shape[0] != self.n_faces:
            raise ValueError(f"expected {self.n_faces} per-triangle values, got {per_triangle.shape[0]}")
        first = np.full(self.n_source_faces, -1, dtype=np.int64)
        tri = np.arange(self.n_faces - 1, -1, -1)
        first[self.source_face[tri]] = tri  # written in reverse so the first triangle wins
        return per_triangle[np.maximum(first, 0)]

    def from_source_faces(self, per_source_face: np.ndarray) -> np.ndarray:
        """One value per file face (n_source_faces, ...) to per-triangle values (F, ...)."""
        per_source_face = np.asarray(per_source_face)
        if per_source_face.shape[0] != self.n_source_faces:
            raise ValueError(f"expected {self.n_source_faces} per-face values, got {per_source_face.shape[0]}")
        return per_source_face[self.source_face]


def from_arrays(vertices, faces, path: str | None = None, source_face=None, n_source_faces=None) -> Mesh:
    """Build a validated `Mesh` from arrays: vertices (V, 3), faces (F, 3).

    Raises `MeshError` naming ``path`` (or "<arrays>") for no faces, NaN/inf coordinates, indices out of
    range or wrong shapes."""
    where = path or "<arrays>"
    try:
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{where}: mesh data is not numeric ({exc})") from None
    if faces.size == 0 or faces.ndim != 2:
        raise MeshError(f"{where}: the file has no faces")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] == 0:
        raise MeshError(f"{where}: vertices must be an (V, 3) array, got shape {vertices.shape}")
    if faces.shape[1] != 3:
        raise MeshError(f"{where}: faces must be triangles (F, 3), got shape {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        if not np.all(np.isfinite(faces)) or np.any(faces != np.round(faces)):
            raise MeshError(f"{where}: face indices are not integers")
    faces = faces.astype(np.int64)
    if not np.all(np.isfinite(vertices)):
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])
        raise MeshError(f"{where}: vertex {bad} has a NaN or infinite coordinate")
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= vertices.shape[0]:
        bad = int(np.flatnonzero((faces < 0).any(axis=1) | (faces >= vertices.shape[0]).any(axis=1))[0])
        raise MeshError(
            f"{where}: face {bad} refers to vertex {faces[bad].tolist()}, out of range for {vertices.shape[0]} vertices"
        )
    if source_face is None:
        source_face = np.arange(faces.shape[0], dtype=np.int64)
        n_source_faces = faces.shape[0]
    else:
        source_face = np.asarray(source_face)
        n_source_faces = int(source_face.max()) + 1 if n_source_faces is None else int(n_source_faces)
        if source_face.shape != (faces.shape[0],) or not np.issubdtype(source_face.dtype, np.integer):
            raise ValueError(f"source_face must be ({faces.shape[0]},) integers, got {source_face.shape} {source_face.dtype}")
        if source_face.min() < 0 or source_face.max() >= n_source_faces:
            raise ValueError(f"source_face values must be in [0, {n_source_faces}), got {source_face.min()}..{source_face.max()}")
    return Mesh(
        vertices=np.ascontiguousarray(vertices),
        faces=np.ascontiguousarray(faces),
        source_face=np.asarray(source_face, dtype=np.int64),
        n_source_faces=int(n_source_faces),
        path=str(path) if path is not None else None,
    )


def normalise_placement(mesh: Mesh) -> Mesh:
    """``mesh`` moved to its area-weighted centroid and scaled to a total area of `PLACEMENT_AREA`.

    The features are invariant to placement and scale by definition, but the decimator is not (its
    collapse thresholds are absolute squared distances, and it loses digits far from the origin), nor is
    ray casting far from the origin: PSB Human/6 scaled by 1000 went from 0.93 to 0.90 after the cut,
    moved by 5,000 units to 0.85. In this frame the preparation depends on the shape and its orientation
    alone. (A turned mesh can still be decimated in another order, ties on flat regions going another way:
    another tessellation of the same shape, as a preparation variant is; the features themselves are
    invariant to rotation.) `PLACEMENT_AREA` is the PSB meshes' median, so the scale the development set
    was decimated at before this frame existed. Triangles are unchanged. Returns ``mesh`` itself when it
    is already there (to within 1e-12)."""
    area = mesh.face_areas
    total = float(area.sum())
    if not total > 0:
        return mesh  # all triangles degenerate: nothing to measure the scale by
    centre = (area[:, None] * mesh.face_centroids).sum(axis=0) / total
    scale = np.sqrt(PLACEMENT_AREA / total)
    if abs(scale - 1.0) < 1e-12 and np.abs(centre).max() < 1e-12 * np.sqrt(PLACEMENT_AREA):
        return mesh
    return Mesh(vertices=(mesh.vertices - centre) * scale, faces=mesh.faces, source_face=mesh.source_face,
                n_source_faces=mesh.n_source_faces, path=mesh.path)


def _umbrella(mesh: Mesh) -> scipy.sparse.csr_matrix:
    """(V, V) the mean over each vertex's neighbours (rows sum to 1; a vertex on no edge has a zero row):
    `Mesh.vertex_graph`'s pattern, row-normalised."""
    adjacency = mesh.vertex_graph.copy()
    adjacency.data[:] = 1.0
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return (scipy.sparse.diags(1.0 / np.maximum(degree, 1.0)) @ adjacency).tocsr()


def offset_correlation(mesh: Mesh) -> float:
    """How much neighbouring vertices agree on the way the surface bends, in [-1, 1], for a connected mesh
    (split vertices joined, windings oriented).

    The correlation, over the vertices, of each vertex's umbrella offset along its normal (the mean of its
    neighbours minus itself) with the mean of its neighbours' offsets. A smooth surface bends the same way
    over a neighbourhood, so neighbouring offsets agree (the PSB meshes: 0.93 median, 0.2 at the least,
    fine or decimated to 1,500 triangles); independent noise on each vertex pushes a vertex and its
    neighbours' mean apart in opposite directions, so they disagree (below 0 with noise of 0.2% of the
    diagonal). A flat mesh, or one too small to tell, gives 1."""
    if mesh.n_faces < 2:
        return 1.0
    umbrella = _umbrella(mesh)
    corner_vertex = mesh.faces.reshape(-1)
    corner_cross = np.repeat(mesh._face_cross, 3, axis=0)
    vertex_normals = np.stack([np.bincount(corner_vertex, corner_cross[:, k], minlength=mesh.n_vertices)
                               for k in range(3)], axis=1)  # (V, 3) area-weighted
    vertex_normals /= np.maximum(np.linalg.norm(vertex_normals, axis=1), 1e-300)[:, None]
    offsets = np.einsum("ij,ij->i", umbrella @ mesh.vertices - mesh.vertices, vertex_normals)
    used = np.bincount(corner_vertex, minlength=mesh.n_vertices) > 0
    a, b = offsets[used], (umbrella @ offsets)[used]
    if a.std() == 0 or b.std() == 0:
        return 1.0
    return float(np.corrcoef(a, b)[0, 1])


def median_normal_angle(mesh: Mesh) -> float:
    """The median angle in degrees between the normals of triangles that share an edge (0 for none)."""
    angles = mesh.face_adjacency_angle
    return float(np.degrees(np.median(angles))) if angles.size else 0.0


def is_noisy(mesh: Mesh) -> bool:
    """Whether the vertices carry noise (a raw scan, a jittered export): neighbouring offsets disagree
    (`offset_correlation` below `NOISE_CORRELATION`) and the surface is rough (`median_normal_angle` above
    `NOISE_ANGLE`). The angle alone cannot tell noise from a coarse mesh (a PSB Human decimated to 800
    triangles has 27 degrees); the angle test keeps nearly flat parts, where few offsets are non-zero and
    the correlation is least reliable, out of the rule (the PSB mesh of lowest correlation, 0.22, is a CAD
    part, Bearing/341, with a median angle of 0). The
    features read the triangles' normals: noise of 0.3% of the diagonal took 3 of 4 PSB shapes to another
    category."""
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
    umbrella = _umbrella(mesh)
    vertices = mesh.vertices.copy()
    for _ in range(int(steps)):
        vertices += shrink * (umbrella @ vertices - vertices)
        vertices += inflate * (umbrella @ vertices - vertices)
    return Mesh(vertices=vertices, faces=mesh.faces, source_face=mesh.source_face,
                n_source_faces=mesh.n_source_faces, path=mesh.path)


def merge_coincident_vertices(mesh: Mesh) -> Mesh:
    """``mesh`` with vertices of identical coordinates made one, so triangles that touch share edges.

    Exporters split vertices along UV seams and for flat shading, and some write triangle soups: the split
    surface falls apart into pieces whose geodesics stop at the seams (one seam across a PSB Human took it
    from 0.93 to 0.57; eight seams gave it another category). Triangle order and ``source_face`` are
    unchanged. Returns ``mesh`` itself when no two vertices the triangles use coincide (all 304 PSB
    meshes)."""
    used = np.unique(mesh.faces)
    positions = mesh.vertices[used]
    _, first, inverse = np.unique(positions, axis=0, return_index=True, return_inverse=True)
    if first.size == used.size:
        return mesh
    # the kept vertices stay in file order (the decimator's result depends on it): a file whose seams
    # were appended as copies comes back exactly
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    remap = np.zeros(mesh.n_vertices, dtype=np.int64)
    remap[used] = rank[inverse.reshape(-1)]
    return Mesh(vertices=positions[first[order]], faces=remap[mesh.faces], source_face=mesh.source_face,
                n_source_faces=mesh.n_source_faces, path=mesh.path)


def orient_faces(mesh: Mesh) -> Mesh:
    """``mesh`` with every triangle wound like its neighbours and every closed part's normals outward.

    The features (shape context angles and spin images are taken about the face normal) and the graph
    cut's convex/concave test read the winding, and files from the wild often mix windings or come inside
    out (clockwise OBJ and STL exports): on an inside-out PSB Human every face was mislabelled. A patch
    is a set of triangles joined through manifold edges (edges of exactly two triangles; a non-manifold
    edge never decides). Within a patch the winding of its lowest-numbered triangle spreads (two
    triangles that run along their shared edge in the same direction disagree); then a patch whose
    volume about its own centroid is negative is flipped whole (exact for a closed patch, the sign of
    "normals point away from the middle" for an open one). A patch that cannot be oriented (a Moebius
    strip) keeps the winding it has. Triangle order and the vertices are unchanged, so per-triangle
    values stay valid; a flipped triangle (a, b, c) becomes (c, b, a), so a file written reversed comes
    back exactly.

    Returns ``mesh`` itself when no triangle changes (a consistent, outward mesh keeps its cache keys)."""
    faces = mesh.faces
    n = mesh.n_faces
    sides = faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)  # (3F, 2) directed sides
    _, side_edge = mesh._face_edges
    on_edge = np.bincount(side_edge, minlength=int(side_edge.max()) + 1)
    manifold = on_edge[side_edge] == 2
    order = np.argsort(side_edge[manifold], kind="stable")
    side_ids = np.flatnonzero(manifold)[order].reshape(-1, 2)  # (M, 2) the two sides of each manifold edge
    f, g = side_ids[:, 0] // 3, side_ids[:, 1] // 3
    same_direction = sides[side_ids[:, 0], 0] == sides[side_ids[:, 1], 0]  # (M,) one of f, g is flipped
    keep = f != g
    f, g, same_direction = f[keep], g[keep], same_direction[keep]
    # two nodes per triangle (t: as wound, t + F: flipped); a consistent pair joins (f, g) and (f', g'),
    # an inconsistent one (f, g') and (f', g)
    a = np.r_[f, f + n]
    b = np.r_[np.where(same_direction, g + n, g), np.where(same_direction, g, g + n)]
    graph = scipy.sparse.coo_matrix((np.ones(a.size), (a, b)), shape=(2 * n, 2 * n))
    _, node_label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    # orientation is decided per patch: triangles joined through manifold edges
    n_comp, component = scipy.sparse.csgraph.connected_components(
        scipy.sparse.coo_matrix((np.ones(f.size), (f, g)), shape=(n, n)), directed=False)
    root = np.full(n_comp, n, dtype=np.int64)
    np.minimum.at(root, component, np.arange(n))
    root_label = node_label[root[component]]  # (F,) the class of each triangle's patch root, as wound
    flip = node_label[n:] == root_label
    orientable = np.ones(n_comp, dtype=bool)
    orientable[component[node_label[:n] == node_label[n:]]] = False
    flip &= orientable[component]

    area = mesh.face_areas
    patch_area = np.bincount(component, area, minlength=n_comp)
    weighted = area[:, None] * mesh.face_centroids
    centre = np.stack([np.bincount(component, weighted[:, k], minlength=n_comp) for k in range(3)], axis=1)
    centre /= np.maximum(patch_area, 1e-300)[:, None]
    rel = mesh.triangles - centre[component][:, None, :]
    signed = np.einsum("ij,ij->i", rel[:, 0], np.cross(rel[:, 1], rel[:, 2])) * np.where(flip, -1.0, 1.0)
    volume = np.bincount(component, signed, minlength=n_comp)
    # a flat patch has no inside: rounding must not flip it
    inside_out = orientable & (volume < -1e-9 * patch_area ** 1.5)
    flip ^= inside_out[component]
    if not flip.any():
        return mesh
    new_faces = faces.copy()
    new_faces[flip] = faces[flip][:, ::-1]
    return Mesh(vertices=mesh.vertices, faces=new_faces, source_face=mesh.source_face,
                n_source_faces=mesh.n_source_faces, path=mesh.path)


# -- text tokens ------------------------------------------------------------------------------
# The text formats (OFF, ASCII PLY, OBJ) are parsed with numpy over the file's bytes: token boundaries and
# line numbers come from array operations and numbers from one np.fromstring call, so loading never loops
# over faces in Python.
_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32, 0]] = True


class _Tokens:
    """Whitespace-separated tokens of a byte buffer: start (T,), end (T,) and line (T,) of each token."""

    def __init__(self, data: bytes, comment: int | None = None):
        chars = np.frombuffer(data, dtype=np.uint8)
        blank = _WHITESPACE[chars]
        newline_at = np.flatnonzero(chars == 10)
        if comment is not None and data.find(bytes([comment])) >= 0:
            # everything from the comment character to the end of its line is blank
            newline = chars == 10
            line_of_char = np.cumsum(newline, dtype=np.int64) - newline
            hashes = np.cumsum(chars == comment, dtype=np.int64)
            line_start = np.r_[0, newline_at + 1][: line_of_char[-1] + 1]
            before_line = hashes[line_start] - (chars[line_start] == comment)
            blank |= (hashes - before_line[line_of_char]) > 0
            chars = np.where(blank, np.uint8(32), chars)
        self.chars = chars
        solid = ~blank
        self.start = np.flatnonzero(solid[1:] & blank[:-1]) + 1
        self.end = np.flatnonzero(solid[:-1] & blank[1:]) + 1
        if solid.size and solid[0]:
            self.start = np.r_[0, self.start]
        if solid.size and solid[-1]:
            self.end = np.r_[self.end, solid.size]
        self.line = np.searchsorted(newline_at, self.start)  # newlines before each token

    def __len__(self) -> int:
        return int(self.start.size)

    def text(self, i: int) -> str:
        return self.chars[self.start[i] : self.end[i]].tobytes().decode("latin-1")

    def numbers(self, first: int, stop: int, where: str, what: str) -> np.ndarray:
        """(stop - first,) float64 values of tokens first..stop-1; MeshError if one is not a number."""
        if stop <= first:
            return np.zeros(0, np.float64)
        text = self.chars[self.start[first] : self.end[stop - 1]].tobytes().decode("latin-1")
        return _parse_numbers(text, stop - first, where, what)

    def lines(self, first_token: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """For the non-empty lines from token ``first_token`` on: index of each line's first token (N,) and
        its token count (N,)."""
        line = self.line[first_token:]
        first = np.flatnonzero(np.r_[True, line[1:] != line[:-1]]) if line.size else np.zeros(0, np.int64)
        counts = np.diff(np.r_[first, line.size])
        return first + first_token, counts


def _parse_numbers(text: str, expected: int, where: str, what: str) -> np.ndarray:
    try:
        values = np.fromstring(text, dtype=np.float64, sep=" ")
    except ValueError:
        values = None
    if values is None or values.size != expected:
        raise MeshError(f"{where}: {what} contain a value that is not a number")
    return values


def _as_indices(values: np.ndarray, where: str, what: str) -> np.ndarray:
    if values.size and (not np.all(np.isfinite(values)) or np.any(values != np.round(values))):
        raise MeshError(f"{where}: {what} contain a value that is not an integer")
    if values.size and np.abs(values).max() > 2**62:
        raise MeshError(f"{where}: {what} contain an integer out of range")
    return values.astype(np.int64)


def _fan_triangulate(corners: np.ndarray, first: np.ndarray, sizes: np.ndarray, where: str):
    """Polygons stored flat: polygon p has corners corners[first[p] : first[p] + sizes[p]].

    Returns triangles (F, 3) and source_face (F,): each polygon of k corners becomes the fan of k - 2
    triangles around its first corner, in file order."""
    if sizes.size and sizes.min() < 3:
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise MeshError(f"{where}: face {bad} has {int(sizes[bad])} corners (a face needs at least 3)")
    n_tri = sizes - 2
    source_face = np.repeat(np.arange(sizes.size, dtype=np.int64), n_tri)
    fan_start = np.cumsum(n_tri) - n_tri
    j = np.arange(source_face.size, dtype=np.int64) - fan_start[source_face]
    base = first[source_face]
    triangles = np.stack([corners[base], corners[base + j + 1], corners[base + j + 2]], axis=1)
    return triangles, source_face


# -- OFF ------------------------------------------------------------------------------------------
def _read_off(data: bytes, where: str):
    """OFF (also COFF/NOFF/...): header, counts, one vertex per line, one polygon per line ("k i1 .. ik",
    optionally followed by a colour). Text after the last face line (MeshLab scripts) is ignored."""
    tok = _Tokens(data, comment=ord("#"))
    if len(tok) == 0:
        raise MeshError(f"{where}: the file has no data (only blanks or comments)")
    head = tok.text(0)
    if not head.upper().endswith("OFF") or len(head) > 6:
        raise MeshError(f"{where}: not an OFF file (it starts with '{head[:40]}', expected 'OFF')")
    if len(tok) > 1 and tok.text(1).upper() == "BINARY":
        raise MeshError(f"{where}: binary OFF is not supported (save it as ASCII OFF, PLY or OBJ)")
    if len(tok) < 3:
        raise MeshError(f"{where}: the OFF header has no vertex and face counts")
    counts = _as_indices(tok.numbers(1, 3, where, "the OFF counts"), where, "the OFF counts")
    n_vertices, n_faces = int(counts[0]), int(counts[1])
    if n_vertices < 0 or n_faces < 0:
        raise MeshError(f"{where}: negative vertex or face count in the OFF header")
    if n_faces == 0:
        raise MeshError(f"{where}: the file has no faces")
    # the data starts on the line after the counts
    line_first, line_size = tok.lines(2)
    line_first, line_size = line_first[1:], line_size[1:]
    if line_first.size < n_vertices + n_faces:
        raise MeshError(
            f"{where}: the file ends early: the header announces {n_vertices} vertices and {n_faces} faces, "
            f"but only {line_first.size} data lines follow"
        )
    v_first, v_size = line_first[:n_vertices], line_size[:n_vertices]
    f_first, f_size = line_first[n_vertices : n_vertices + n_faces], line_size[n_vertices : n_vertices + n_faces]
    if v_size.size and v_size.min() < 3:
        bad = int(np.flatnonzero(v_size < 3)[0])
        raise MeshError(f"{where}: vertex {bad} has {int(v_size[bad])} coordinates, expected 3")
    start = int(line_first[0])
    stop = int(f_first[-1] + f_size[-1])
    values = tok.numbers(start, stop, where, "the vertex and face lines")
    vertices = values[(v_first - start)[:, None] + np.arange(3)] if n_vertices else np.zeros((0, 3))
    sizes = _as_indices(values[f_first - start], where, "the face sizes")
    short = (sizes < 0) | (sizes + 1 > f_size)
    if short.any():
        bad = int(np.flatnonzero(short)[0])
        raise MeshError(f"{where}: face {bad} announces {int(sizes[bad])} corners but its line has fewer")
    corners = values[np.repeat(f_first - start + 1, sizes) + _ranks(sizes)]  # drops optional colours
    return vertices, corners, np.cumsum(sizes) - sizes, sizes


# -- PLY ------------------------------------------------------------------------------------------
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _ply_header(data: bytes, where: str):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshError(f"{where}: not a PLY file (no 'ply' magic line or no 'end_header')")
    body_start = data.find(b"\n", end)
    body_start = len(data) if body_start < 0 else body_start + 1
    fmt, elements, comments = None, [], []
    for raw in data[:end].decode("latin-1").splitlines()[1:]:
        words = raw.split()
        if not words:
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "comment":
            comments.append(raw.strip()[len("comment") :].strip())
        elif words[0] == "element" and len(words) == 3:
            try:
                elements.append((words[1], int(words[2]), []))
            except ValueError:
                raise MeshError(f"{where}: PLY header line '{raw.strip()}' has a bad count") from None
        elif words[0] == "property" and elements:
            if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
                elements[-1][2].append((words[4], _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], None, _PLY_TYPES[words[1]]))
            else:
                raise MeshError(f"{where}: PLY header line '{raw.strip()}' is not a property this reader knows")
        elif words[0] in ("obj_info",):
            continue
        elif words[0] not in ("element", "property"):
            raise MeshError(f"{where}: PLY header line '{raw.strip()}' is not understood")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshError(f"{where}: PLY format '{fmt}' is not ascii, binary_little_endian or binary_big_endian")
    if any(count < 0 for _, count, _ in elements):
        raise MeshError(f"{where}: PLY header has a negative element count")
    return fmt, elements, comments, body_start


def read_ply_elements(path) -> tuple[dict[str, dict[str, np.ndarray]], list[str]]:
    """Every element and property of a PLY file, in file order, and its header comments.

    Returns ({element: {property: values}}, comments). A scalar property gives (N,) values; a list
    property gives a tuple (flat values (sum of sizes,), sizes (N,)). Raises MeshError naming the file."""
    path = Path(path)
    where = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    return _read_ply_data(data, where)


def _read_ply_data(data: bytes, where: str):
    fmt, elements, comments, body_start = _ply_header(data, where)
    if fmt == "ascii":
        return _ply_ascii(data[body_start:], elements, where), comments
    order = "<" if fmt == "binary_little_endian" else ">"
    return _ply_binary(memoryview(data)[body_start:], elements, order, where), comments


def _ply_ascii(body: bytes, elements, where: str):
    tok = _Tokens(body)
    line_first, line_size = tok.lines()
    values = tok.numbers(0, len(tok), where, "the PLY data")
    out, row = {}, 0
    for name, count, props in elements:
        if row + count > line_first.size:
            raise MeshError(f"{where}: the file ends early: element '{name}' announces {count} rows")
        col = line_first[row : row + count].copy()
        end = col + line_size[row : row + count]
        row += count
        out[name] = {}
        for prop, size_type, item_type in props:
            if np.any(col >= end):
                raise MeshError(f"{where}: a '{name}' row has fewer values than its properties")
            if size_type is None:
                out[name][prop] = _cast(values[col], item_type, where, prop)
                col = col + 1
            else:
                sizes = _as_indices(values[col], where, f"the '{prop}' sizes")
                if np.any(sizes < 0) or np.any(col + 1 + sizes > end):
                    raise MeshError(f"{where}: a '{name}' row has a '{prop}' list longer than its line")
                flat_at = np.repeat(col + 1, sizes) + _ranks(sizes)
                out[name][prop] = (_cast(values[flat_at], item_type, where, prop), sizes)
                col = col + 1 + sizes
    return out


def _cast(values: np.ndarray, item_type: str, where: str, prop: str) -> np.ndarray:
    """ASCII PLY values (N,) float64 as the header's type; MeshError when an integer one does not fit."""
    dtype = np.dtype(item_type)
    if dtype.kind in "iu" and values.size:
        info = np.iinfo(dtype)
        if not np.all(np.isfinite(values)) or values.min() < info.min or values.max() > info.max:
            raise MeshError(f"{where}: property '{prop}' has a value out of range for its type {dtype.name}")
    return values.astype(dtype)


def _ranks(sizes: np.ndarray) -> np.ndarray:
    """0..sizes[i]-1 for every i, concatenated."""
    total = int(sizes.sum())
    return np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(sizes) - sizes, sizes)


def _ply_binary(body: memoryview, elements, order: str, where: str):
    buf = np.frombuffer(body, dtype=np.uint8)
    out, pos = {}, 0
    for name, count, props in elements:
        if not props:  # an element without properties takes no bytes
            out[name] = {}
            continue
        if all(size_type is None for _, size_type, _ in props):
            dtype = np.dtype([(p, order + t) for p, _, t in props])
            nbytes = dtype.itemsize * count
            if pos + nbytes > buf.size:
                raise MeshError(f"{where}: the file ends early: element '{name}' needs {nbytes} bytes")
            rows = buf[pos : pos + nbytes].view(dtype) if count else np.zeros(0, dtype)
            out[name] = {p: rows[p].astype(t) for p, _, t in props}
            pos += nbytes
            continue
        row_start = _ply_row_starts(buf, pos, count, props, order, name, where)
        out[name] = {}
        col = row_start[:-1].copy()
        for prop, size_type, item_type in props:
            if size_type is None:
                out[name][prop] = _gather(buf, col, order + item_type)
                col = col + np.dtype(item_type).itemsize
            else:
                sizes = _gather(buf, col, order + size_type).astype(np.int64)
                col = col + np.dtype(size_type).itemsize
                item = np.dtype(item_type).itemsize
                at = np.repeat(col, sizes) + _ranks(sizes) * item
                out[name][prop] = (_gather(buf, at, order + item_type), sizes)
                col = col + sizes * item
        pos = int(row_start[-1])
    return out


def _gather(buf: np.ndarray, offsets: np.ndarray, dtype: str) -> np.ndarray:
    """Values of ``dtype`` at byte offsets (N,) of buf (offsets are already checked to be in range)."""
    dt = np.dtype(dtype)
    if offsets.size == 0:
        return np.zeros(0, dt.newbyteorder("="))
    raw = buf[offsets[:, None] + np.arange(dt.itemsize)]
    return raw.reshape(-1).view(dt).astype(dt.newbyteorder("="))


def _ply_row_starts(buf, pos, count, props, order, name, where) -> np.ndarray:
    """(count + 1,) byte offsets of each row of an element with list properties, and its end.

    Usually every row has lists of one size (all triangles, all quads): that is checked with arrays. Rows
    of mixed sizes (triangles and quads in one binary file) need one pass over the rows."""
    fixed = []  # bytes before each list's size field, per property
    for _, size_type, item_type in props:
        fixed.append(np.dtype(size_type or item_type).itemsize)

    def row_size_at(p: int) -> int | None:
        size = 0
        for (prop, size_type, item_type), head in zip(props, fixed):
            if size_type is None:
                size += head
                continue
            if p + size + head > buf.size:
                return None
            n = int(buf[p + size : p + size + head].view(order + size_type)[0])
            if n < 0:
                return None
            size += head + n * np.dtype(item_type).itemsize
        return size

    if count == 0:
        return np.array([pos], dtype=np.int64)
    if pos + count * sum(fixed) > buf.size:  # every row needs at least its scalars and list sizes
        raise MeshError(f"{where}: the file ends early: element '{name}' announces {count} rows")
    first = row_size_at(pos)
    if first is None:
        raise MeshError(f"{where}: the file ends early or is corrupt in element '{name}'")
    starts = pos + first * np.arange(count + 1, dtype=np.int64)
    if starts[-1] <= buf.size and _uniform_rows(buf, starts, props, fixed, order, first):
        return starts
    starts = np.empty(count + 1, dtype=np.int64)
    starts[0] = p = pos
    for i in range(count):  # mixed polygon sizes: each row's size depends on the one before
        size = row_size_at(p)
        if size is None or p + size > buf.size:
            raise MeshError(f"{where}: the file ends early or is corrupt in element '{name}' (row {i})")
        p += size
        starts[i + 1] = p
    return starts


def _uniform_rows(buf, starts, props, fixed, order, row_size) -> bool:
    """True when every row, read as if all lists had the first row's sizes, has exactly those sizes."""
    offset, col = 0, starts[:-1]
    for (prop, size_type, item_type), head in zip(props, fixed):
        if size_type is not None:
            n0 = int(buf[col[0] + offset : col[0] + offset + head].view(order + size_type)[0])
            if not np.all(_gather(buf, col + offset, order + size_type) == n0):
                return False
            offset += head + n0 * np.dtype(item_type).itemsize
        else:
            offset += head
    return offset == row_size


def _read_ply(data: bytes, where: str):
    elements, _ = _read_ply_data(data, where)
    vertex = elements.get("vertex")
    if vertex is None or not all(k in vertex and not isinstance(vertex[k], tuple) for k in "xyz"):
        raise MeshError(f"{where}: the PLY file has no vertex element with x, y, z")
    vertices = np.stack([vertex[k] for k in "xyz"], axis=1).astype(np.float64)
    face = elements.get("face", {})
    lists = [face[k] for k in ("vertex_indices", "vertex_index") if isinstance(face.get(k), tuple)]
    if not lists or lists[0][1].size == 0:
        raise MeshError(f"{where}: the file has no faces")
    corners, sizes = lists[0]
    first = np.cumsum(sizes) - sizes
    return vertices, corners.astype(np.float64), first, sizes


# -- OBJ ------------------------------------------------------------------------------------------
def _read_obj(data: bytes, where: str):
    """OBJ: 'v x y z' and 'f a b c ...' lines (corners 'i', 'i/t', 'i//n', 'i/t/n'; negative indices count
    back from the last vertex defined). Other lines (vt, vn, g, usemtl, ...) are ignored; faces keep file order."""
    tok = _Tokens(data, comment=ord("#"))
    if len(tok) == 0:
        raise MeshError(f"{where}: the file has no data (only blanks or comments)")
    line_first, line_size = tok.lines()
    head_len = tok.end[line_first] - tok.start[line_first]
    head_char = tok.chars[tok.start[line_first]]
    is_v = (head_len == 1) & (head_char == ord("v"))
    is_f = (head_len == 1) & (head_char == ord("f"))
    if not is_f.any():
        raise MeshError(f"{where}: the file has no faces")
    v_first, v_size = line_first[is_v] + 1, line_size[is_v] - 1
    f_first, f_size = line_first[is_f] + 1, line_size[is_f] - 1
    if v_size.size and v_size.min() < 3:
        bad = int(np.flatnonzero(v_size < 3)[0])
        raise MeshError(f"{where}: vertex {bad} has {int(v_size[bad])} coordinates, expected 3")
    # keep only the numbers wanted: x y z of v lines, and the vertex index (before any '/') of f corners
    v_tok = (v_first[:, None] + np.arange(3)).reshape(-1)
    f_tok = np.repeat(f_first, f_size) + _ranks(f_size)
    wanted = np.sort(np.r_[v_tok, f_tok])
    chars = tok.chars.copy()
    delta = np.zeros(chars.size + 1, dtype=np.int64)
    np.add.at(delta, tok.start[wanted], 1)
    np.add.at(delta, tok.end[wanted], -1)
    keep = np.cumsum(delta[:-1]) > 0
    # drop '/t/n' after a corner's vertex index: from a token's first slash to its end
    slash = chars == ord("/")
    if slash.any():
        starts = np.zeros(chars.size, dtype=np.int64)
        starts[tok.start] = 1
        token_of_char = np.cumsum(starts) - 1
        slashes = np.cumsum(slash)
        before = slashes[tok.start] - slash[tok.start]
        inside = token_of_char >= 0
        keep &= ~(inside & ((slashes - before[np.maximum(token_of_char, 0)]) > 0))
    chars[~keep] = 32
    values = _parse_numbers(chars.tobytes().decode("latin-1"), wanted.size, where, "the v and f lines")
    value_of = np.empty(len(tok), dtype=np.float64)
    value_of[wanted] = values
    vertices = value_of[v_tok].reshape(-1, 3)
    written = _as_indices(value_of[f_tok], where, "the face lines")
    # OBJ counts from 1 (so 0 is out of range); negative indices count back from the vertices defined so far
    v_before = np.searchsorted(line_first[is_v], np.repeat(line_first[is_f], f_size))
    corners = np.where(written < 0, written + v_before, written - 1)
    first = np.cumsum(f_size) - f_size
    return vertices, corners.astype(np.float64), first, f_size.astype(np.int64)


# -- any format -----------------------------------------------------------------------------------
def _read_with_trimesh(path: Path, where: str, suffix: str):
    import trimesh  # imported here: it is slow to import and only these formats need it

    try:
        loaded = trimesh.load(str(path), process=False, force="mesh")
        vertices = np.asarray(loaded.vertices, dtype=np.float64)
        faces = np.asarray(loaded.faces)
    except MeshError:
        raise
    except Exception as exc:  # trimesh raises many kinds; all mean the same to the user
        raise MeshError(f"{where}: cannot read the file as {suffix[1:].upper()} ({type(exc).__name__}: {exc})") from None
    if faces.size == 0:
        raise MeshError(f"{where}: the file has no faces")
    return vertices, faces


_POLYGON_READERS = {".off": _read_off, ".ply": _read_ply, ".obj": _read_obj}


def load_mesh(path) -> Mesh:
    """Read OFF, OBJ, PLY, STL, GLB or glTF into a `Mesh`.

    OFF, PLY and OBJ polygons are fan-triangulated around their first corner and `source_face` maps each
    triangle to its face in the file; every face of the file is kept, degenerate or duplicated ones too.
    STL, GLB and glTF are read by trimesh and their coincident vertices merged
    (`merge_coincident_vertices`: STL stores each triangle's corners apart), so triangles that touch share
    edges.

    Raises `MeshError` naming the file for anything unreadable: missing, empty, unsupported suffix, not a
    mesh, no faces, NaN/inf coordinates, indices out of range."""
    path = Path(path)
    where = str(path)
    if not path.exists():
        raise MeshError(f"{where}: no such file")
    if path.is_dir():
        raise MeshError(f"{where}: is a folder, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"{where}: unsupported format '{suffix}' (supported: {', '.join(MESH_SUFFIXES)})")
    try:
        data = path.read_bytes() if suffix in _POLYGON_READERS else None
        empty = path.stat().st_size == 0
    except OSError as exc:
        raise MeshError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    if empty:
        raise MeshError(f"{where}: the file is empty")
    if suffix not in _POLYGON_READERS:
        vertices, faces = _read_with_trimesh(path, where, suffix)
        return merge_coincident_vertices(from_arrays(vertices, faces, path=where))
    with np.errstate(over="ignore", invalid="ignore"):  # out-of-range numbers become inf/NaN, caught below
        vertices, corners, first, sizes = _POLYGON_READERS[suffix](data, where)
    corners = _as_indices(np.asarray(corners), where, "the face corners")
    if not np.all(np.isfinite(vertices)):
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])
        raise MeshError(f"{where}: vertex {bad} has a NaN or infinite coordinate")
    out = (corners < 0) | (corners >= vertices.shape[0])
    if out.any():
        bad_corner = int(np.flatnonzero(out)[0])
        bad = int(np.searchsorted(first, bad_corner, side="right") - 1)
        raise MeshError(
            f"{where}: face {bad} refers to a vertex out of range (the file has {vertices.shape[0]} vertices)"
        )
    triangles, source_face = _fan_triangulate(corners, first, sizes, where)
    return from_arrays(vertices, triangles, path=where, source_face=source_face, n_source_faces=sizes.size)
