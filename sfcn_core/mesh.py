"""Triangle meshes: the `Mesh` value with its derived geometry, built from arrays or polygons.

A `Mesh` holds the triangles the rest of the library works on. Derived quantities (normals, areas,
adjacency, dihedral angles, components) are computed lazily, once, and cached on the value, as trimesh does.
Files are read by `sfcn_core.read_mesh.load_mesh` (one reader module per format), repairs (joining,
orientation, placement, denoising) live in `sfcn_core.repair`.

Correspondence with the user's file is kept in `source_face`: triangle ``t`` comes from face
``source_face[t]`` of the file (polygons are fan-triangulated by `from_polygons`, so several triangles can
share a source face; a PLY triangle strip is one source face too). Labels are written back per source face
with `Mesh.to_source_faces`.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from .errors import SFCNError

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl", ".glb", ".gltf")  # the formats `read_mesh.load_mesh` reads
# An edge on more faces than this links them in a chain, not all k(k-1)/2 pairs: such fans only come from
# broken files (thousands of triangles collapsed onto one edge), where all pairs would not fit in memory.
MAX_EDGE_FAN = 16
CONTACT_NEIGHBOURS = 8  # nearest vertices (faces) searched for one of another part, `Mesh.vertex_contacts`
# cached values of the faces alone, which `Mesh.with_vertices` passes on
_TOPOLOGY_CACHES = ("_unique_edges", "used_vertices", "border_edges", "vertex_parts")


def stable_order(keys: np.ndarray, bound: int) -> np.ndarray:
    """(N,) int64: np.argsort(keys, kind="stable") of non-negative int64 ``keys`` (N,) below ``bound``.

    Each key is packed with its position into one int64 and the packed values are sorted in place, which
    numpy does several times faster than a stable argsort on millions of keys (the SIMD sort serves plain
    sorts only); the same order, ties by position. Keys too wide to pack take the argsort."""
    keys = np.asarray(keys, dtype=np.int64)
    shift = max(int(keys.size - 1).bit_length(), 1)
    if int(max(bound - 1, 0)).bit_length() + shift > 63:
        return np.argsort(keys, kind="stable")
    packed = keys << shift
    packed |= np.arange(keys.size, dtype=np.int64)
    packed.sort()
    packed &= (1 << shift) - 1
    return packed


def running_count(mask: np.ndarray) -> np.ndarray:
    """(N,) int64: np.cumsum(mask) of a boolean ``mask`` (N,), the number of True up to each position.

    numpy sums bools through a slow casting loop that keeps the GIL for the whole call, which freezes a
    viewer whose loader thread reads a big mesh; cast first and summed as int32 (int64 past 2^31 values),
    it is several times faster and lets other threads run (BENCHMARKS.md, "Viewer stalls: progress
    repaints and messages")."""
    counter = np.int32 if mask.size < 2**31 else np.int64
    return np.cumsum(np.asarray(mask).astype(counter), dtype=counter).astype(np.int64, copy=False)


class MeshError(SFCNError, ValueError):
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

    @cached_property
    def used_vertices(self) -> np.ndarray:
        """(V_used,) int64 sorted ids of the vertices some triangle uses (np.unique of the faces, by a mask)."""
        used = np.zeros(self.n_vertices, dtype=bool)
        used[self.faces.reshape(-1)] = True
        return np.flatnonzero(used)

    @property
    def name(self) -> str:
        return Path(self.path).name if self.path else "<array mesh>"

    def with_vertices(self, vertices: np.ndarray) -> Mesh:
        """The same triangles on new vertex positions (V, 3) (moved, scaled, smoothed): a new `Mesh` that
        shares this one's connectivity caches (edges, face_edges, used_vertices), which depend on the faces
        alone, so a big mesh's repairs do not rebuild them."""
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.shape != self.vertices.shape:
            raise ValueError(f"vertices must be {self.vertices.shape}, got {vertices.shape}")
        moved = Mesh(vertices=vertices, faces=self.faces, source_face=self.source_face,
                     n_source_faces=self.n_source_faces, path=self.path)
        for name in _TOPOLOGY_CACHES:
            if name in self.__dict__:
                moved.__dict__[name] = self.__dict__[name]
        return moved

    # -- per-face geometry -------------------------------------------------------------------
    @cached_property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) corner positions."""
        return self.vertices[self.faces]

    @cached_property
    def triangles_cross(self) -> np.ndarray:
        """(F, 3) cross product of each triangle's sides ab x ac: the normal times twice the area."""
        # coordinate by coordinate on contiguous (F,) columns, without the (F, 3, 3) corner array: a third of
        # the time of np.cross on millions of faces, and the same numbers
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = self._corner_coordinates()
        bx -= ax
        by -= ay
        bz -= az
        cx -= ax
        cy -= ay
        cz -= az
        cross = np.empty((3, self.n_faces))
        np.multiply(by, cz, out=cross[0])
        cross[0] -= bz * cy
        np.multiply(bz, cx, out=cross[1])
        cross[1] -= bx * cz
        np.multiply(bx, cy, out=cross[2])
        cross[2] -= by * cx
        return np.ascontiguousarray(cross.T)

    def _corner_coordinates(self) -> list[list[np.ndarray]]:
        """[corner][axis] (F,) fresh contiguous arrays: the coordinates of each triangle's corners a, b, c."""
        columns = np.ascontiguousarray(self.vertices.T)
        corners = np.ascontiguousarray(self.faces.T)
        return [[axis[corner] for axis in columns] for corner in corners]

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(F,) triangle areas; zero for degenerate triangles."""
        return 0.5 * np.linalg.norm(self.triangles_cross, axis=1)

    @cached_property
    def vertex_areas(self) -> np.ndarray:
        """(V,) a third of the area of each vertex's triangles, the lumped mass (0 for vertices in no triangle)."""
        return np.bincount(self.faces.reshape(-1), np.repeat(self.face_areas / 3.0, 3), minlength=self.n_vertices)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit normals. A degenerate triangle borrows the normal of an adjacent triangle that has
        one (so features and dihedral angles stay finite), or +z where none does."""
        cross = self.triangles_cross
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
        # summed corner by corner on contiguous columns, without the (F, 3, 3) corner array: the numbers of
        # triangles.mean(axis=1), several times faster on millions of faces
        a, b, c = self._corner_coordinates()
        centroids = np.empty((3, self.n_faces))
        for k in range(3):
            np.add(a[k], b[k], out=centroids[k])
            centroids[k] += c[k]
            centroids[k] /= 3.0
        return np.ascontiguousarray(centroids.T)

    @property
    def total_area(self) -> float:
        return float(self.face_areas.sum())

    # -- edges -------------------------------------------------------------------------------
    @cached_property
    def _unique_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique undirected edges (E, 2) and, for each of the 3F face sides, its edge id (3F,)."""
        sides = self.faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
        # one int64 key per side (low * V + high sorts as the pair does), uniqued by hand: several times faster
        # than np.unique(axis=0), and every step lets other threads run (np.unique's inverse and a cumsum over
        # bools hold the GIL for 0.1 s on millions of sides; the viewer's loader thread runs this)
        n = max(self.n_vertices, 1)
        key = np.minimum(sides[:, 0], sides[:, 1]).astype(np.int64) * n + np.maximum(sides[:, 0], sides[:, 1])
        order = stable_order(key, n * n)
        sorted_key = key[order]
        first = np.empty(key.size, dtype=bool)
        first[:1] = True
        np.not_equal(sorted_key[1:], sorted_key[:-1], out=first[1:])
        side_edge = np.empty(key.size, dtype=np.int64)
        side_edge[order] = running_count(first) - 1
        edges = np.stack(np.divmod(sorted_key[first], n), axis=1)
        return edges.astype(np.int64), side_edge

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique undirected vertex pairs."""
        return self._unique_edges[0]

    @property
    def face_edges(self) -> np.ndarray:
        """(F, 3) int64 the row of `edges` of each triangle's sides ab, bc, ca."""
        return self._unique_edges[1].reshape(-1, 3)

    @cached_property
    def border_edges(self) -> np.ndarray:
        """(E,) bool: the `edges` only one triangle has (hole rims, open borders, cracks)."""
        return np.bincount(self.face_edges.reshape(-1), minlength=self.edges.shape[0]) == 1

    @property
    def border_vertices(self) -> np.ndarray:
        """(V,) bool: the vertices of `border_edges`."""
        on_border = np.zeros(self.n_vertices, dtype=bool)
        on_border[self.edges[self.border_edges].reshape(-1)] = True
        return on_border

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

        An edge on k faces gives all k(k-1)/2 pairs, so non-manifold edges connect every face on them, up to
        k = `MAX_EDGE_FAN`; a larger fan is linked in a chain (k - 1 pairs, in face order). Sides whose two
        corners are one vertex (a collapsed triangle) are no edge between faces."""
        side_edge = self._unique_edges[1]
        side_face = np.arange(3 * self.n_faces, dtype=np.int64) // 3  # a ufunc lets other threads run; repeat not
        order = stable_order(side_edge, self._unique_edges[0].shape[0])
        sorted_edge = side_edge[order]
        starts = np.flatnonzero(np.r_[True, sorted_edge[1:] != sorted_edge[:-1]])
        counts = np.diff(np.r_[starts, sorted_edge.size])
        edges = self._unique_edges[0]
        counts[edges[sorted_edge[starts], 0] == edges[sorted_edge[starts], 1]] = 0  # a collapsed side
        pair_list, edge_list = [], []
        for c in np.unique(counts[counts >= 2]):  # a few distinct sizes: 2, rarely 3 or more
            group_starts = starts[counts == c]
            if c > MAX_EDGE_FAN:
                i = np.arange(int(c) - 1)
                j = i + 1
            else:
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
        key = pairs[:, 0] * self.n_faces + pairs[:, 1]  # (a, b) order as one int64
        order = stable_order(key, self.n_faces * self.n_faces)
        if not np.any(key[order[1:]] == key[order[:-1]]):  # no duplicates (the usual case): one sort is enough
            return pairs[order], pair_edge[order]
        order = np.lexsort((-self.edge_lengths[pair_edge], key))
        pairs, pair_edge, key = pairs[order], pair_edge[order], key[order]
        first = np.r_[True, key[1:] != key[:-1]]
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

    # -- parts that touch ------------------------------------------------------------------------
    @cached_property
    def vertex_parts(self) -> tuple[int, np.ndarray]:
        """(number of vertex-connected parts of the used vertices, part  # (V,) int of each vertex; a vertex
        no triangle uses has a part of its own, not counted)."""
        e, n = self.edges, self.n_vertices
        # the edges' pattern alone: vertex_graph's lengths cost three times the components on a big mesh
        pattern = scipy.sparse.coo_matrix((np.ones(e.shape[0], dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
        n_comp, comp = scipy.sparse.csgraph.connected_components(pattern.tocsr(), directed=False)
        return n_comp - (n - self.used_vertices.size), comp

    @cached_property
    def vertex_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Where parts touch without sharing vertices: ``pairs  # (C, 2) int64`` (a < b, vertices of
        different vertex-connected parts) and ``lengths  # (C,) float64``, each vertex joined to its nearest
        vertex of another part (among its CONTACT_NEIGHBOURS nearest) when that is within the vertex's mean
        edge length. Empty for a mesh in one part, or whose parts are apart."""
        used = self.used_vertices
        n_parts, comp = self.vertex_parts
        if n_parts <= 1:
            return np.zeros((0, 2), np.int64), np.zeros(0)
        edges, lengths = self.edges, self.edge_lengths
        degree = np.bincount(edges.reshape(-1), minlength=self.n_vertices)
        reach = np.bincount(edges.reshape(-1), np.repeat(lengths, 2), minlength=self.n_vertices)
        reach = reach / np.maximum(degree, 1)
        points = self.vertices[used]
        k = min(CONTACT_NEIGHBOURS + 1, used.size)
        distance, near = cKDTree(points).query(points, k=k)
        distance, near = distance.reshape(used.size, k), near.reshape(used.size, k)
        other = (comp[used[near]] != comp[used][:, None]) & (distance <= reach[used][:, None])
        found = other.any(axis=1)
        first = np.argmax(other, axis=1)[found]  # the nearest vertex of another part
        a, b = used[found], used[near[found, first]]
        n = self.n_vertices
        key, at = np.unique(np.minimum(a, b) * n + np.maximum(a, b), return_index=True)  # found from both ends
        pairs = np.stack(np.divmod(key, n), axis=1).astype(np.int64)
        return pairs, np.maximum(distance[found, first][at], 1e-12)  # a zero length would be no edge at all

    @cached_property
    def pieces(self) -> tuple[int, np.ndarray]:
        """(number of pieces, piece  # (V,) int64 of each vertex): the `vertex_parts` joined where they touch
        (`vertex_contacts`), so the components of the features' geodesic graph; a piece is a shape apart
        from the rest of the file. An unused vertex is a piece of its own, not counted."""
        n_parts, part = self.vertex_parts
        if n_parts < 2:
            return n_parts, part.astype(np.int64)
        pairs = part[self.vertex_contacts[0]]  # (C, 2) the parts that touch
        n = int(part.max()) + 1
        n_all, group = scipy.sparse.csgraph.connected_components(
            scipy.sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)), directed=False)
        return n_all - (self.n_vertices - self.used_vertices.size), group[part].astype(np.int64)

    @cached_property
    def face_contacts(self) -> np.ndarray:
        """(C', 2) int64 face pairs (a < b) across `vertex_contacts`: where the mesh has any, each face to the
        nearest face centroid of another part (among its CONTACT_NEIGHBOURS nearest) within its longest
        edge."""
        if self.vertex_contacts[0].shape[0] == 0:
            return np.zeros((0, 2), np.int64)
        part = self.vertex_parts[1][self.faces[:, 0]]
        centroids = self.face_centroids
        corners = self.triangles
        longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
        k = min(CONTACT_NEIGHBOURS + 1, self.n_faces)
        distance, near = cKDTree(centroids).query(centroids, k=k)
        distance, near = distance.reshape(self.n_faces, k), near.reshape(self.n_faces, k)
        other = (part[near] != part[:, None]) & (distance <= longest[:, None])
        found = np.flatnonzero(other.any(axis=1))
        b = near[found, np.argmax(other[found], axis=1)]
        n = self.n_faces
        key = np.unique(np.minimum(found, b) * n + np.maximum(found, b))
        return np.stack(np.divmod(key, n), axis=1).astype(np.int64)

    @cached_property
    def _components(self) -> tuple[int, np.ndarray]:
        return face_components(self.n_faces, self.face_adjacency)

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


def face_components(n_faces: int, pairs: np.ndarray) -> tuple[int, np.ndarray]:
    """(number of components, (n_faces,) int64 component id) of the graph of ``pairs`` (A, 2), numbered as
    `scipy.sparse.csgraph.connected_components` numbers them (by each component's smallest face).

    Root hooking with pointer jumping in whole-array numpy steps: each round hooks every root to the smallest
    root it shares a pair with, then jumps pointers until each face points at its root. Written so, not with
    csgraph, because csgraph holds the GIL for the whole call (a fraction of a second on a mesh of a million
    faces), and the viewer's loader thread would freeze its GUI thread that long."""
    parent = np.arange(n_faces, dtype=np.int64)
    a, b = np.asarray(pairs, dtype=np.int64).reshape(-1, 2).T
    while True:
        root_a, root_b = parent[a], parent[b]
        differ = root_a != root_b
        if not differ.any():
            break
        a, b, root_a, root_b = a[differ], b[differ], root_a[differ], root_b[differ]
        # the larger root points at the smaller: labels fall along every pointer, so no cycle forms
        np.minimum.at(parent, np.maximum(root_a, root_b), np.minimum(root_a, root_b))
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    roots, labels = np.unique(parent, return_inverse=True)  # each root is its component's smallest face
    return int(roots.size), labels.astype(np.int64)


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
            raise ValueError(f"source_face must be ({faces.shape[0]},) integers, "
                             f"got {source_face.shape} {source_face.dtype}")
        if source_face.min() < 0 or source_face.max() >= n_source_faces:
            raise ValueError(f"source_face values must be in [0, {n_source_faces}), "
                             f"got {source_face.min()}..{source_face.max()}")
    return Mesh(
        vertices=np.ascontiguousarray(vertices),
        faces=np.ascontiguousarray(faces),
        source_face=np.asarray(source_face, dtype=np.int64),
        n_source_faces=int(n_source_faces),
        path=str(path) if path is not None else None,
    )


def from_polygons(vertices, corners, sizes, path: str | None = None) -> Mesh:
    """Build a validated `Mesh` from polygons stored flat: vertices (V, 3), corners (sum of sizes,) integer
    vertex ids, sizes (P,) corners per polygon (polygon p has the ``sizes[p]`` corners from
    ``sum(sizes[:p])`` on).

    Each polygon of k corners becomes the fan of k - 2 triangles around its first corner, in file order, and
    `source_face` maps each triangle to its polygon (``n_source_faces`` = P); degenerate and duplicated
    polygons are kept. Raises `MeshError` naming ``path`` (or "<arrays>") for no polygons, NaN/inf
    coordinates, corners out of range or polygons of fewer than 3 corners."""
    where = path or "<arrays>"
    vertices = np.asarray(vertices, dtype=np.float64)
    corners, sizes = np.asarray(corners), np.asarray(sizes)
    if sizes.size == 0:
        raise MeshError(f"{where}: the file has no faces")
    if not (np.issubdtype(corners.dtype, np.integer) and np.issubdtype(sizes.dtype, np.integer)):
        raise MeshError(f"{where}: face corners are not integers")
    corners, sizes = corners.astype(np.int64).reshape(-1), sizes.astype(np.int64).reshape(-1)
    if sizes.min() < 0 or int(sizes.sum()) != corners.size:
        raise ValueError(f"sizes must be >= 0 and sum to the {corners.size} corners, got a sum of {int(sizes.sum())}")
    if vertices.ndim == 2 and not np.all(np.isfinite(vertices)):
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])
        raise MeshError(f"{where}: vertex {bad} has a NaN or infinite coordinate")
    first = np.cumsum(sizes) - sizes
    out = (corners < 0) | (corners >= vertices.shape[0])
    if out.any():
        bad = int(np.searchsorted(first, int(np.flatnonzero(out)[0]), side="right") - 1)
        raise MeshError(
            f"{where}: face {bad} refers to a vertex out of range (the file has {vertices.shape[0]} vertices)"
        )
    if sizes.min() < 3:
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise MeshError(f"{where}: face {bad} has {int(sizes[bad])} corners (a face needs at least 3)")
    n_tri = sizes - 2
    source_face = np.repeat(np.arange(sizes.size, dtype=np.int64), n_tri)
    j = np.arange(source_face.size, dtype=np.int64) - (np.cumsum(n_tri) - n_tri)[source_face]
    base = first[source_face]
    triangles = np.stack([corners[base], corners[base + j + 1], corners[base + j + 2]], axis=1)
    return from_arrays(vertices, triangles, path=path, source_face=source_face, n_source_faces=sizes.size)
