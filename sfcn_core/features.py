"""Per-face geometric features (thesis section 4): AGD, shape context and spin image, 95 channels.

Channel order (`CHANNEL_NAMES`): ``agd`` (1), ``shape_context[0..29]`` (5 x 6, row-major: log-distance bin
r, then angle bin a, channel ``r * 6 + a``), ``spin_image[0..63]`` (8 x 8, row-major: beta row i, alpha column
j, channel ``i * 8 + j``). Every histogram sums to 1.

Definitions, tied to the thesis and what this implementation chose:

* Geodesic distance (4.1): shortest paths on the vertex graph with edge lengths (`Mesh.vertex_graph`), by
  `scipy.sparse.csgraph.dijkstra`. The graph is symmetric, so Dijkstra from T *target* vertices gives a
  (T, V) matrix of every vertex's distance to each target. A face's distance to a target is the mean of its 3
  vertices' distances, as the thesis approximates the face AGD from its 3 vertices.
* Targets. Exact mode (``n_targets=None``): every vertex that belongs to a triangle. Scalable mode (the
  default, ``n_targets=DEFAULT_N_TARGETS``): T targets by geodesic farthest-point sampling, starting from a
  seeded vertex index; the Dijkstra run from each pick is the distance row it needs, so sampling costs
  nothing extra and the total is O(T (V log V) + F T) instead of O(V^2 log V + F V). The picks depend only on
  distances, so they are invariant to rotation, translation and uniform scale.
* Weights. Each target stands for part of the surface: in exact mode a vertex weighs its vertex area (a third
  of its triangles' area); a farthest-point target weighs the vertex area of its geodesic Voronoi cell (the
  vertices nearer to it than to any other target). So "the distribution of all other vertices" is an
  area-weighted distribution: sampled mode estimates the same quantity as exact mode, and a remeshed or
  subdivided copy gives nearly the same features (the thesis asks for invariance to subdivision and
  simplification), where a vertex count would follow the triangulation's density. A component whose area is
  zero falls back to equal weights.
* AGD (4.1): per vertex, the weighted mean distance to the targets; per face the mean of its 3 vertices;
  then mapped to [0, 1] per mesh by (a - min) / (max - min) (0 everywhere when constant).
* Shape context (4.2): 5 logarithmic bins of r = geodesic distance / the mesh's mean geodesic distance (the
  area-weighted mean of the vertex AGD; Belongie et al.'s normalisation by the mean distance), edges
  logspace(1/8, 2) as in their paper, r below 1/8 in the first bin and above 2 in the last; x 6 uniform bins
  of the angle in [0, pi] between the face normal and the Euclidean direction from the face centroid to the
  target (a target at the centroid counts as pi/2). Bins are half-open, [k pi/6, (k+1) pi/6): a target
  in the face's plane (|beta| <= 1e-9 R, such as the face's own corners) has angle pi/2 and falls in bin 3.
* Spin image (4.3): oriented point = face centroid p and face normal n; beta = n . (x - p), alpha =
  sqrt(|x - p|^2 - beta^2). The thesis replaces the fixed bin size by 8 uniform bins per axis; the axes
  span their full possible range on the mesh: with R the largest distance of a vertex from the area-weighted
  surface centroid, |x - p| <= 2R, so alpha in [0, 2R] and beta in [-2R, 2R], 8 bins each (nothing is ever
  clipped, and R is invariant to rotation, translation, scale and subdivision). Where a file holds several
  shapes apart (`piece_frames`), each is measured in its own frame (its centroid and R), as it would be
  alone. Row i = 0 is the highest
  beta, as in the thesis's i = floor((W/2 - beta) / b) with W = 4R, b = R/2 (so an in-plane target, beta
  snapped to 0, is in row 4); column j = floor(alpha / (R/4)), 0 the smallest alpha.
* Parts that touch (not in the thesis): a mesh in several vertex-connected parts (a chair whose legs are
  meshes of their own pushed into the seat, a model written part by part) gets contact edges in its
  geodesic graph (`geodesic_graph`, `Mesh.vertex_contacts`): each vertex to its nearest vertex of another
  part, where that is within the vertex's mean edge length, weighed by their distance. So touching parts
  are measured as the one surface they make, as their triangles would be if they shared vertices (without
  it, each part's features were its own shape's, and the bundled models named and labelled such meshes
  as nothing they are: BENCHMARKS.md, "Parts that touch"). A mesh in one part is unchanged.
* Several components, boundaries, unreachable vertices: distances only count within a face's own
  component of that graph; targets that Dijkstra cannot reach (inf) are left out of the face's
  histograms and AGD. Farthest-point sampling picks unreached vertices first, so every component gets at least
  one target (T is raised to the number of components where needed) and every output is finite. Boundaries
  need no rule: paths simply go around holes. Vertices in no triangle are ignored.

Histograms are accumulated with `np.bincount` over (face, bin) flat indices, over chunks of faces and of
targets, so memory stays bounded (about `_CHUNK_ELEMENTS` face-target pairs at a time); exact mode keeps the
whole (V, V) distance matrix only while it fits in `_EXACT_KEEP_BYTES`, else computes it twice in chunks.
Precision: distances are stored as float32; beta and |x - p|^2 are formed in float64 (they cancel for near
pairs) and the in-plane snap is done there, the rest of the binning in float32. So a pair within float32
rounding of a bin edge may fall in either neighbouring bin: against an all-float64 version, a rare face
differs by one target's weight.

`mesh_features` is the cached entry point every caller uses (`sfcn_core.cache`, kind "features").
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from . import cache, shape_features
from .mesh import Mesh

FEATURE_VERSION = 1  # bump when any definition below changes: it is part of the cache key
CONTACT_VERSION = 1  # in the key of meshes with `Mesh.vertex_contacts` only (the rest keep their entries)
PIECES_VERSION = 1  # in the key of meshes with `piece_frames` only (several shapes in one file)
# `piece_frames`: a piece of more than this share of the area is a shape of its own, measured in its own frame
PIECE_SHARE = 0.1
N_SC_DIST, N_SC_ANGLE = 5, 6
N_SPIN = 8
N_CHANNELS = 1 + N_SC_DIST * N_SC_ANGLE + N_SPIN * N_SPIN  # 95
CHANNEL_NAMES = (
    ("agd",)
    + tuple(f"shape_context[{k}]" for k in range(N_SC_DIST * N_SC_ANGLE))
    + tuple(f"spin_image[{k}]" for k in range(N_SPIN * N_SPIN))
)
SC_SLICE = slice(1, 1 + N_SC_DIST * N_SC_ANGLE)
SPIN_SLICE = slice(SC_SLICE.stop, N_CHANNELS)
SC_R_MIN, SC_R_MAX = 1.0 / 8.0, 2.0  # shape-context log bins, in units of the mean geodesic distance

DEFAULT_N_TARGETS = 256
_CHUNK_ELEMENTS = 1 << 21  # face-target pairs per vectorised step (about 16 MB per float64 temporary)
_EXACT_KEEP_BYTES = 512 << 20  # exact mode keeps the full distance matrix below this size
_SOURCE_CHUNK_BYTES = 64 << 20  # exact mode: Dijkstra rows per call
_IN_PLANE = 1e-9  # |beta| at most this (in units of the radius R) is on the face's plane


@dataclass(frozen=True)
class FeatureSettings:
    """How features are computed. ``n_targets=None`` is exact mode (every vertex is a target)."""

    n_targets: int | None = DEFAULT_N_TARGETS
    seed: int = 0
    extra: tuple[str, ...] = ()  # groups of `sfcn_core.shape_features` appended after the 95 channels

    def __post_init__(self):
        if self.n_targets is not None and int(self.n_targets) < 1:
            raise ValueError(f"n_targets must be None (exact) or >= 1, got {self.n_targets}")
        object.__setattr__(self, "extra", shape_features.check_groups(self.extra))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["extra"] = list(self.extra)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> FeatureSettings:
        return cls(**{f.name: data[f.name] for f in dataclasses.fields(cls) if f.name in data})


def channel_names(settings: FeatureSettings = FeatureSettings()) -> tuple[str, ...]:
    """Names of the channels `mesh_features` returns for these settings: the 95, then the extra groups'."""
    return CHANNEL_NAMES + shape_features.channel_names(settings.extra)


# -- the geodesic graph -----------------------------------------------------------------------
def geodesic_graph(mesh: Mesh) -> scipy.sparse.csr_matrix:
    """(V, V) symmetric: `Mesh.vertex_graph` with the `Mesh.vertex_contacts` between touching parts."""
    pairs, lengths = mesh.vertex_contacts
    if pairs.shape[0] == 0:
        return mesh.vertex_graph
    n = mesh.n_vertices
    contact = scipy.sparse.coo_matrix((np.r_[lengths, lengths], (np.r_[pairs[:, 0], pairs[:, 1]],
                                                                  np.r_[pairs[:, 1], pairs[:, 0]])), shape=(n, n))
    return (mesh.vertex_graph + contact.tocsr()).tocsr()


# -- targets ------------------------------------------------------------------------------------
def _vertex_weights(mesh: Mesh, used: np.ndarray, graph: scipy.sparse.csr_matrix) -> np.ndarray:
    """(V,) vertex areas, with equal weights inside any component of zero area; 0 where unused."""
    area = mesh.vertex_areas
    n_comp, comp = scipy.sparse.csgraph.connected_components(graph, directed=False)
    comp_area = np.bincount(comp, area, minlength=n_comp)
    flat = used & (comp_area[comp] <= 0)
    weights = np.where(used, area, 0.0)
    weights[flat] = 1.0 if not (weights > 0).any() else weights[weights > 0].min()
    return weights


def farthest_point_targets(mesh: Mesh, n_targets: int, seed: int = 0, progress=None,
                           graph: scipy.sparse.csr_matrix | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic farthest-point sampling of target vertices.

    Returns ``targets  # (T,) int64`` and ``distances  # (T, V) float32`` (Dijkstra from each target; inf
    where unreachable). The first target is a seeded random used vertex; then each pick is the vertex
    farthest from all picks so far, an unreached component first. T = min(max(n_targets, components), used
    vertices). ``progress(fraction)`` is called every few picks. ``graph``: `geodesic_graph(mesh)` when
    None."""
    graph = geodesic_graph(mesh) if graph is None else graph
    used = np.zeros(mesh.n_vertices, bool)
    used[mesh.faces.reshape(-1)] = True
    n_used = int(used.sum())
    n_comp = scipy.sparse.csgraph.connected_components(graph, directed=False)[0] - (mesh.n_vertices - n_used)
    n = min(max(int(n_targets), n_comp), n_used)
    nearest = np.full(mesh.n_vertices, np.inf)
    nearest[~used] = -1.0  # never picked
    start = np.random.default_rng(seed).choice(np.flatnonzero(used))
    targets = np.empty(n, np.int64)
    rows = np.empty((n, mesh.n_vertices), np.float32)
    pick = int(start)
    for k in range(n):
        targets[k] = pick
        d = scipy.sparse.csgraph.dijkstra(graph, directed=True, indices=pick)  # graph is symmetric
        rows[k] = d
        np.minimum(nearest, d, out=nearest, where=used)
        pick = int(np.argmax(nearest))
        if progress is not None and k % 16 == 15:
            progress((k + 1) / n)
    return targets, rows


def _voronoi_weights(distances: np.ndarray, vertex_weight: np.ndarray) -> np.ndarray:
    """(T,) the weight of the vertices nearest to each target; distances (T, V)."""
    reached = np.isfinite(distances).any(axis=0) & (vertex_weight > 0)
    nearest = np.argmin(distances[:, reached], axis=0)
    return np.bincount(nearest, vertex_weight[reached], minlength=distances.shape[0])


# -- distance providers -----------------------------------------------------------------------
class _Distances:
    """Rows of target-to-vertex distances in chunks: ``chunks()`` yields (target slice, (Tc, V) float32)."""

    def __init__(self, mesh: Mesh, settings: FeatureSettings, used: np.ndarray, vertex_weight: np.ndarray,
                 progress, graph: scipy.sparse.csr_matrix):
        self.mesh = mesh
        self.graph = graph
        self.step = max(1, _SOURCE_CHUNK_BYTES // (4 * max(mesh.n_vertices, 1)))
        if settings.n_targets is None:
            self.targets = np.flatnonzero(used)
            self.weights = vertex_weight[self.targets]
            self._rows = None
            if not _exact_too_large(mesh, used):
                self._rows = np.concatenate([rows for _, rows in self._dijkstra_chunks(progress)])
        else:
            self.targets, self._rows = farthest_point_targets(mesh, settings.n_targets, settings.seed, progress,
                                                              graph)
            self.weights = _voronoi_weights(self._rows, vertex_weight)

    @property
    def n_chunks(self) -> int:
        return -(-self.targets.size // self.step)

    def _dijkstra_chunks(self, progress=None):
        for start in range(0, self.targets.size, self.step):
            sl = slice(start, min(start + self.step, self.targets.size))
            d = scipy.sparse.csgraph.dijkstra(self.graph, directed=True, indices=self.targets[sl])
            if progress is not None:
                progress(sl.stop / self.targets.size)
            yield sl, d.astype(np.float32)

    def chunks(self, progress=None):
        if self._rows is None:
            yield from self._dijkstra_chunks(progress)
        else:
            for start in range(0, self.targets.size, self.step):
                sl = slice(start, min(start + self.step, self.targets.size))
                yield sl, self._rows[sl]


# -- features -----------------------------------------------------------------------------------
def _span(progress, lo: float, hi: float):
    """``progress`` seen through [lo, hi], or None."""
    if progress is None:
        return None
    return lambda fraction: progress(lo + (hi - lo) * min(max(fraction, 0.0), 1.0))


def compute_features(mesh: Mesh, settings: FeatureSettings = FeatureSettings(), progress=None) -> np.ndarray:
    """The 95 feature channels of every triangle: ``features  # (F, 95) float32`` (see module docstring).

    ``progress(fraction)``, if given, is called a few dozen times with a fraction in [0, 1]; to cancel, let it
    raise (the exception propagates, nothing is cached)."""
    n_faces, n_vertices = mesh.n_faces, mesh.n_vertices
    faces = mesh.faces
    used = np.zeros(n_vertices, bool)
    used[faces.reshape(-1)] = True
    graph = geodesic_graph(mesh)
    vertex_weight = _vertex_weights(mesh, used, graph)
    exact_on_the_fly = settings.n_targets is None and _exact_too_large(mesh, used)
    first = 0.0 if exact_on_the_fly else (0.5 if settings.n_targets is None else 0.4)
    dist = _Distances(mesh, settings, used, vertex_weight, _span(progress, 0.0, first), graph)
    split = 0.5 if exact_on_the_fly else first + 0.02  # end of pass 1
    w = dist.weights.astype(np.float64)

    # pass 1: vertex AGD (weighted mean distance to the reachable targets) and the mesh's geodesic scale
    agd_sum = np.zeros(n_vertices)
    reach_w = np.zeros(n_vertices)
    for sl, rows in dist.chunks(_span(progress, first, split)):
        finite = np.isfinite(rows)
        agd_sum += w[sl] @ np.where(finite, rows, 0.0)
        reach_w += w[sl] @ finite
    vertex_agd = np.divide(agd_sum, reach_w, out=np.zeros(n_vertices), where=reach_w > 0)
    scale = float(np.sum(vertex_agd * vertex_weight) / max(np.sum(vertex_weight), 1e-300))
    if not np.isfinite(scale) or scale <= 0:
        scale = 1.0
    face_agd = vertex_agd[faces].mean(axis=1)
    lo, hi = face_agd.min(), face_agd.max()
    agd = (face_agd - lo) / (hi - lo) if hi > lo else np.zeros(n_faces)

    # Euclidean frame for the spin image: centred on the surface centroid, in units of its radius R; per
    # piece (`Mesh.pieces`), so that each of several shapes in one file reads as it would alone
    vertex_frame = piece_frames(mesh)
    if vertex_frame is None:
        if mesh.total_area > 0:
            centre = (mesh.face_centroids * mesh.face_areas[:, None]).sum(axis=0) / mesh.total_area
        else:
            centre = mesh.vertices[used].mean(axis=0)
        radius = float(np.linalg.norm(mesh.vertices[used] - centre, axis=1).max())
        radius = radius if radius > 0 else 1.0
        points = (mesh.vertices - centre) / radius  # (V, 3)
        centroids = (mesh.face_centroids - centre) / radius  # (F, 3)
    else:
        points, centroids = _in_piece_frames(mesh, vertex_frame, used)
    normals = mesh.face_normals  # (F, 3)

    # pass 2: histograms. Bins are found by comparing with the bin edges (no arccos or log per pair).
    sc = np.zeros((n_faces, N_SC_DIST * N_SC_ANGLE))
    spin = np.zeros((n_faces, N_SPIN * N_SPIN))
    total = np.zeros(n_faces)
    dist_edges = scale * np.geomspace(SC_R_MIN, SC_R_MAX, N_SC_DIST + 1)[1:-1]  # 4 inner edges
    cos_edges = np.cos(np.pi * np.arange(1, N_SC_ANGLE) / N_SC_ANGLE)  # 5 inner edges, decreasing
    cos_edges[np.isclose(cos_edges, 0.0, atol=1e-12)] = 0.0  # the pi/2 edge exactly: in-plane targets
    # beta and |x - p|^2 in float64 (they cancel when x is near p), the rest of the pair geometry in float32
    # (the bulk of the pair arithmetic, where float32 is faster: BENCHMARKS.md, "Features")
    plane_offset = np.einsum("ij,ij->i", normals, centroids)  # (F,) n . p
    centroid_sq = np.einsum("ij,ij->i", centroids, centroids)  # (F,) |p|^2
    dist_edges32 = (3.0 * dist_edges).astype(np.float32)  # compared with 3x the face distance
    pass2 = _span(progress, split, 1.0)
    for chunk_index, (sl, rows) in enumerate(dist.chunks()):
        rows_t = np.ascontiguousarray(rows.T)  # (V, Tc): face gathers read contiguous rows
        tw = w[sl]
        tx = points[dist.targets[sl]]  # (Tc, 3)
        tx_sq = np.einsum("ij,ij->i", tx, tx)[None, :]
        n_t = tw.size
        step = max(1, _CHUNK_ELEMENTS // max(n_t, 1))
        for f0 in range(0, n_faces, step):
            f1 = min(f0 + step, n_faces)
            fc = f1 - f0
            fv = faces[f0:f1]
            d = rows_t[fv[:, 0]] + rows_t[fv[:, 1]]
            d += rows_t[fv[:, 2]]  # 3x the face-to-target geodesic distance, (fc, Tc) float32
            ok = np.isfinite(d)
            weight = np.where(ok, tw[None, :], 0.0) if not ok.all() else np.broadcast_to(tw, d.shape)
            sc_bin = np.zeros(d.shape, np.int8)  # becomes dist_bin * 6 + angle_bin
            for edge in dist_edges32:
                np.add(sc_bin, d > edge, out=sc_bin, casting="unsafe")
            sc_bin *= N_SC_ANGLE
            del d
            beta64 = normals[f0:f1] @ tx.T  # (fc, Tc)
            beta64 -= plane_offset[f0:f1, None]
            # a face's own corners and coplanar neighbours have beta = 0 up to rounding, exactly on a bin
            # edge of both histograms: snap them to 0 so rounding (a rotation, a shift) cannot move them
            beta64[np.abs(beta64) <= _IN_PLANE] = 0.0
            euclid64 = centroids[f0:f1] @ tx.T
            euclid64 *= -2.0
            euclid64 += tx_sq
            euclid64 += centroid_sq[f0:f1, None]  # |x - p|^2
            beta = beta64.astype(np.float32)
            euclid = euclid64.astype(np.float32)
            del beta64, euclid64
            beta_sq = beta * beta
            np.maximum(euclid, beta_sq, out=euclid)
            alpha = np.subtract(euclid, beta_sq, out=beta_sq)
            np.sqrt(alpha, out=alpha)
            np.sqrt(euclid, out=euclid)
            cos = np.divide(beta, euclid, out=np.zeros_like(beta), where=euclid > 0)  # 0 at the centroid
            del euclid
            for c in cos_edges:
                np.add(sc_bin, cos <= c, out=sc_bin, casting="unsafe")
            del cos
            beta *= -(N_SPIN / 4.0)
            beta += 2.0 * (N_SPIN / 4.0)  # (2 - beta) * 2 >= 0: the row, truncated below
            spin_bin = np.minimum(beta.astype(np.int8), N_SPIN - 1)
            spin_bin *= N_SPIN
            alpha *= N_SPIN / 2.0
            spin_bin += np.minimum(alpha.astype(np.int8), N_SPIN - 1)
            del alpha, beta
            local = np.arange(fc, dtype=np.int64)[:, None]
            sc_index = np.add(local * (N_SC_DIST * N_SC_ANGLE), sc_bin, dtype=np.int64)
            spin_index = np.add(local * (N_SPIN * N_SPIN), spin_bin, dtype=np.int64)
            wf = weight.reshape(-1)
            sc[f0:f1] += np.bincount(sc_index.reshape(-1), wf, minlength=fc * N_SC_DIST * N_SC_ANGLE).reshape(fc, -1)
            spin[f0:f1] += np.bincount(spin_index.reshape(-1), wf, minlength=fc * N_SPIN * N_SPIN).reshape(fc, -1)
            total[f0:f1] += weight.sum(axis=1)
            if pass2 is not None:
                pass2((chunk_index + f1 / n_faces) / dist.n_chunks)

    total = np.where(total > 0, total, 1.0)  # cannot happen: every component has a target
    if progress is not None:
        progress(1.0)
    out = np.empty((n_faces, N_CHANNELS), np.float32)
    out[:, 0] = agd
    out[:, SC_SLICE] = sc / total[:, None]
    out[:, SPIN_SLICE] = spin / total[:, None]
    return out


def piece_frames(mesh: Mesh) -> np.ndarray | None:
    """(V,) int64 the piece (`Mesh.pieces`) whose spin-image frame each vertex is measured in, or None for one
    frame for all: where more than one piece holds over PIECE_SHARE of the area (several shapes in one file),
    each such piece is its own frame, and every other piece (small parts apart, specks) is measured in the
    frame of the big piece with the vertex nearest its centre. Unused vertices take the first big piece."""
    n_pieces, piece = mesh.pieces
    if n_pieces < 2:
        return None
    face_piece = piece[mesh.faces[:, 0]]
    area = np.bincount(face_piece, mesh.face_areas, minlength=int(piece.max()) + 1)
    big = np.flatnonzero(area > PIECE_SHARE * mesh.total_area)
    if big.size < 2:
        return None
    used = mesh.used_vertices
    frame = np.full(area.size, big[0], dtype=np.int64)
    frame[big] = big
    small = np.setdiff1d(np.unique(piece[used]), big)
    if small.size:
        on_big = used[np.isin(piece[used], big)]
        count = np.bincount(piece[used], minlength=area.size)
        centre = np.stack([np.bincount(piece[used], mesh.vertices[used, k], minlength=area.size)
                           for k in range(3)], axis=1) / np.maximum(count, 1)[:, None]
        _, nearest = cKDTree(mesh.vertices[on_big]).query(centre[small])
        frame[small] = piece[on_big[nearest]]
    return frame[piece]


def _in_piece_frames(mesh: Mesh, vertex_frame: np.ndarray, used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points  # (V, 3), centroids  # (F, 3)) in the spin-image frame of each vertex's and face's
    `piece_frames`: less the frame piece's own area-weighted surface centroid, over its radius about it
    (over its own used  # (V,) bool vertices)."""
    n = int(vertex_frame.max()) + 1
    own_piece = mesh.pieces[1]
    face_frame = vertex_frame[mesh.faces[:, 0]]
    own = own_piece[mesh.faces[:, 0]] == face_frame  # the frame piece's own faces, not those measured in it
    area = np.where(own, mesh.face_areas, 0.0)
    piece_area = np.maximum(np.bincount(face_frame, area, minlength=n), 1e-300)
    centre = np.stack([np.bincount(face_frame, area * mesh.face_centroids[:, k], minlength=n) for k in range(3)],
                      axis=1) / piece_area[:, None]
    used_ids = np.flatnonzero(used)
    at = used_ids[own_piece[used_ids] == vertex_frame[used_ids]]
    reach = np.zeros(n)
    np.maximum.at(reach, vertex_frame[at], np.linalg.norm(mesh.vertices[at] - centre[vertex_frame[at]], axis=1))
    radius = np.where(reach > 0, reach, 1.0)
    points = (mesh.vertices - centre[vertex_frame]) / radius[vertex_frame, None]
    centroids = (mesh.face_centroids - centre[face_frame]) / radius[face_frame, None]
    return points, centroids


def _exact_too_large(mesh: Mesh, used: np.ndarray) -> bool:
    """Whether exact mode's (V, V) float32 distance matrix is too large to keep (then it is computed twice)."""
    n = int(used.sum())
    return n * mesh.n_vertices * 4 > _EXACT_KEEP_BYTES


def _cache_key(mesh: Mesh, settings: FeatureSettings) -> str:
    # only what the 95 channels depend on: their key is what it was before extra groups existed, and before
    # contact edges for the meshes that have none
    data = {"n_targets": settings.n_targets, "seed": settings.seed}
    if mesh.vertex_contacts[0].shape[0]:
        data["contact"] = CONTACT_VERSION
    if piece_frames(mesh) is not None:
        data["pieces"] = PIECES_VERSION
    return cache.make_key("features", FEATURE_VERSION, mesh.content_hash, data)


def _cached(kind: str, key: str, n_faces: int, n_channels: int, use_cache: bool, compute) -> np.ndarray:
    """compute() -> (F, C) float32 through the disk cache; an entry of the wrong shape, type or with
    non-finite values is recomputed and replaced."""
    if use_cache:
        entry = cache.load(kind, key)
        got = None if entry is None else entry.get("features")
        if (
            got is not None
            and got.shape == (n_faces, n_channels)
            and got.dtype == np.float32
            and np.all(np.isfinite(got))
        ):
            return got
    features = compute()
    if use_cache:
        cache.save(kind, key, {"features": features})
    return features


def mesh_features(mesh: Mesh, settings: FeatureSettings = FeatureSettings(), use_cache: bool = True,
                  progress=None) -> np.ndarray:
    """`compute_features` through the disk cache, then the extra groups (cached apart):
    ``features  # (F, len(channel_names(settings))) float32``, the 95 thesis channels first. ``progress``
    as in `compute_features` (called with 1.0 when everything came from the cache)."""
    features = _cached("features", _cache_key(mesh, settings), mesh.n_faces, N_CHANNELS, use_cache,
                       lambda: compute_features(mesh, settings, progress))
    if settings.extra:
        n_extra = len(channel_names(settings)) - N_CHANNELS
        key = cache.make_key("extra_features", shape_features.EXTRA_VERSION, mesh.content_hash, list(settings.extra))
        extra = _cached("extra_features", key, mesh.n_faces, n_extra, use_cache,
                        lambda: shape_features.compute_extra(mesh, settings.extra))
        features = np.concatenate([features, extra], axis=1)
    if progress is not None:
        progress(1.0)
    return features


# -- field API for the viewer -------------------------------------------------------------------
def _check_features(features: np.ndarray) -> np.ndarray:
    features = np.asarray(features)
    if features.ndim != 2 or features.shape[1] < N_CHANNELS:
        raise ValueError(f"features must have shape (F, C) with the {N_CHANNELS} thesis channels first, "
                         f"got {features.shape}")
    return features




def face_field(features: np.ndarray, name: str) -> np.ndarray:
    """One channel by name: ``agd``, ``shape_context[k]`` (k < 30) or ``spin_image[k]`` (k < 64) -> (F,)."""
    features = _check_features(features)
    if name not in CHANNEL_NAMES:
        raise ValueError(f"unknown feature field {name!r}: "
                         "expected 'agd', 'shape_context[0..29]' or 'spin_image[0..63]'")
    return features[:, CHANNEL_NAMES.index(name)]


def face_histograms(features: np.ndarray, face: int) -> tuple[np.ndarray, np.ndarray]:
    """The histograms of one face as images: shape context (5, 6) (rows: log-distance bins, near first;
    columns: angle to the normal, 0 first) and spin image (8, 8) (rows: beta, highest first; columns: alpha,
    0 first)."""
    features = _check_features(features)
    face = int(face)
    if not 0 <= face < features.shape[0]:
        raise ValueError(f"face {face} is out of range for {features.shape[0]} faces")
    row = features[face]
    return row[SC_SLICE].reshape(N_SC_DIST, N_SC_ANGLE).copy(), row[SPIN_SLICE].reshape(N_SPIN, N_SPIN).copy()


# -- files --------------------------------------------------------------------------------------
def save_features_npz(path, mesh: Mesh, features: np.ndarray, names=CHANNEL_NAMES) -> None:
    """Write ``features`` (F, C) of ``mesh`` as .npz, atomically: ``features`` (n_source_faces, C) float32
    in the file's face order (`Mesh.to_source_faces`) and ``channels`` (C,) fixed-width unicode names
    (``names``); no object arrays, so it loads with ``allow_pickle=False``."""
    import io

    from .atomic import atomic_write_bytes

    features = _check_features(features)
    names = tuple(names)
    if len(names) != features.shape[1]:
        raise ValueError(f"{len(names)} channel names for {features.shape[1]} channels")
    buf = io.BytesIO()
    np.savez(
        buf,
        features=np.ascontiguousarray(mesh.to_source_faces(features), dtype=np.float32),
        channels=np.array(names, dtype=f"<U{max(map(len, names))}"),
    )
    atomic_write_bytes(path, buf.getvalue())


def features_file_job(mesh_path: str, settings: dict, out_path: str | None, use_cache: bool = True):
    """One mesh file for `sfcn features` (a top-level function so worker processes can run it): load,
    `mesh_features`, write ``out_path`` if given. Returns (mesh_path, n_faces, seconds, error message or
    None); a `MeshError` is returned, not raised, so one bad file does not stop a folder."""
    import time

    from .mesh import MeshError
    from .read_mesh import load_mesh

    start = time.perf_counter()
    try:
        mesh = load_mesh(mesh_path)
        feature_settings = FeatureSettings.from_dict(settings)
        feats = mesh_features(mesh, feature_settings, use_cache=use_cache)
        if out_path is not None:
            save_features_npz(out_path, mesh, feats, channel_names(feature_settings))
    except MeshError as exc:
        return mesh_path, 0, time.perf_counter() - start, str(exc)
    except OSError as exc:
        return mesh_path, 0, time.perf_counter() - start, f"{out_path}: cannot write ({exc})"
    return mesh_path, mesh.n_faces, time.perf_counter() - start, None
