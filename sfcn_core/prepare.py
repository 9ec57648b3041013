"""One preparation of a mesh for the network, shared by training and inference.

The network works at a fixed working resolution: a mesh with more than ``work_faces`` triangles is
simplified by quadric decimation (`fast_simplification`, compiled; a big mesh by vertex clustering first,
`cluster_vertices`, see `simplify`) before features and pyramid, and results
are carried back to every triangle of the user's mesh through ``to_work``. This keeps the pyramid's receptive
fields comparable across meshes of 2k..200k faces (the thesis's "same triangulation granularity"
limitation, section 6) and bounds training and inference cost. Meshes at or below ``work_faces`` are used as
they are (``to_work`` is then the identity), except meshes under half of it: those are first split by
midpoint subdivision (each triangle into 4, the surface unchanged) until they reach half, then decimated
like any other: on a coarse mesh every pyramid level covers more of the surface than the network learnt
to read, and coarse copies of PSB shapes lost much of their accuracy before this (BENCHMARKS.md, "Meshes
from elsewhere"; bench/bench_robustness.py). No PSB mesh is that small.

Correspondence: ``to_work[t]`` is the work triangle whose centroid is nearest the centroid of input triangle
``t`` (a k-d tree over work centroids). Labels go the other way by an area-weighted vote of the input
triangles mapped to each work triangle (`work_labels`).

The label round trip (ground truth -> work mesh -> back to the input triangles) bounds the accuracy
reachable at a working resolution (`transfer_accuracy`; bench/bench_prepare.py, BENCHMARKS.md "Preparation
and inference"): what is lost lies along part boundaries, where one coarse triangle straddles two parts.
Exact point-to-triangle distance instead of the nearest centroid kept no more of it at several times the
cost, so the centroid map is kept. Default 4000: the transfer ceiling grows with ``work_faces`` and so does
the network's cost (h); 4000 keeps the forward pass well inside the inference budget and training cheap.

Robustness: decimation is checked (finite output, total area within 5% of the input's, no input triangle
farther than 8% of the bounding-box diagonal from its work triangle, which catches collapsed parts). An
output that fails is retried with less aggressive settings; when all fail, or decimation raises, the
original mesh is used and a `PreparationWarning` says why. On PSB a few meshes lose a part at the default
aggressiveness and pass on the retry.

Repairs before simplification, each reported in the one `PreparationWarning` line: split vertices are
joined (equal ones, then border vertices a hair apart), windings oriented, the mesh placed in a fixed frame
(`repair.normalise_placement`), and vertex noise (a raw scan) smoothed by `denoise` (then placed again).
None of them changes a PSB mesh.
"""
from __future__ import annotations

import dataclasses
import time
import warnings
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import cache
from .errors import Cancelled
from .features import PIECE_SHARE, FeatureSettings, channel_names, mesh_features, piece_frames
from .mesh import Mesh, MeshError, from_arrays
from .pyramid import Pyramid, mesh_pyramid
from .repair import (
    DEBRIS,
    DEBRIS_SHARE,
    ENCLOSED,
    REPEAT,
    REPEATED_CORNER,
    WELD_SHARE,
    implicit_smooth,
    is_noisy,
    median_normal_angle,
    merge_coincident_vertices,
    normalise_placement,
    offset_correlation,
    orient_faces,
    surface_of,
    taubin_smooth,
    weld_close_vertices,
)

DEFAULT_WORK_FACES = 4000
PREPARE_VERSION = 2  # bump when the simplification or the correspondence changes: it keys the cache
# (2: meshes are simplified in `repair.normalise_placement`'s frame)
AREA_TOLERANCE = 0.05  # the work mesh's total area may differ from the input's by this fraction
MAX_GAP = 0.08  # no input centroid farther than this fraction of the bbox diagonal from its work triangle
_AGGRESSIVENESS = (7.0, 3.0, 1.0)  # fast_simplification's ``agg``: tried in order until one passes
# Meshes from this many triangles are first clustered (`cluster_vertices`) to CLUSTER_FACTOR times
# work_faces, then decimated to work_faces: quadric decimation's time grows much faster than the face count,
# clustering's linearly. Below it the mesh is decimated in one call (evened first, below), and clustered to
# CLUSTER_FACTOR times work_faces only where that stalls (`simplify`; no PSB mesh is big enough for either).
# BENCHMARKS.md, "Big meshes".
CLUSTER_MIN_FACES = 400_000
CLUSTER_FACTOR = 16
# The decimator takes about the same share of triangles everywhere in each pass, so a work mesh keeps its
# input's contrasts of density (a part refined four times over stays four times as dense, and the network's
# neighbourhoods, counted in triangles, cover less of it). An uneven mesh (`size_spread` over UNEVEN_SPREAD)
# from EVEN_MIN_FACTOR times work_faces up to CLUSTER_MIN_FACES is therefore first clustered to EVEN_FACTOR
# times work_faces, which thins the dense parts and leaves the coarser ones. Even meshes are not: their work
# meshes stay those the bundled models trained on, which evening would change for nothing (BENCHMARKS.md,
# "Uneven density and T-junction cracks").
EVEN_FACTOR = 4
EVEN_MIN_FACTOR = 6
UNEVEN_SPREAD = 1.5  # how many PSB meshes are over it: BENCHMARKS.md, "Uneven density and T-junction cracks"
# A safety net: the pyramid joins separate components by proximity edges, so h stays proportional to the
# face count even for a triangle soup (BENCHMARKS.md, "Graph pyramid"); a pyramid far larger than the mesh would
# run the network out of memory, so refuse it with a clear error rather than crash.
MIN_NODE_LIMIT = 524_288  # the first stage then gathers (h, 9, 95) floats = 1.8 GB
NODES_PER_FACE_LIMIT = 8
# Below this many triangles a mesh is prepared with a warning: the bundled models' labels of shapes decimated
# further fall apart on some shapes (BENCHMARKS.md, "Meshes of few triangles"), while COSEG's 1,000-triangle
# shapes, which the COSEG model trained on, are labelled as well as any.
FEW_TRIANGLES = 500
# `denoise`: Taubin steps in blocks of SMOOTHING_BLOCK until neighbouring offsets agree as on a clean mesh
SMOOTHING_BLOCK = 5
SMOOTHING_MAX_STEPS = 160
# the work mesh is coarser than the input, so noise the input's own correlation no longer shows can still
# bend the work triangles; 0.85 left the category lost on a quarter of noisy PSB copies (BENCHMARKS.md,
# "Vertex noise")
SMOOTHED_CORRELATION = 0.97
# ... then, on a mesh finer than this, one implicit step over sqrt(F / SMOOTHING_SCALE_FACES) edges, half the
# edge of a 4,000-triangle work mesh: Taubin steps reach one edge further each, and noise several edges wide
# on a dense mesh outlasts them (BENCHMARKS.md, "Vertex noise")
SMOOTHING_SCALE_FACES = 16_000


def variant_work_faces(work_faces: int | None, k: int) -> int | None:
    """Working resolution of preparation variant k: k = 0 is ``work_faces``; then +10%, -10%, +20%, ..."""
    if work_faces is None or k == 0:
        return work_faces
    step = (k + 1) // 2
    return int(round(work_faces * (1 + 0.1 * step * (1 if k % 2 else -1))))


class PreparationWarning(UserWarning):
    """What the preparation found wrong with a mesh: split vertices it joined, windings it reversed, vertex
    noise it smoothed, or a simplification it had to skip (the message names the mesh and what)."""


@dataclass(frozen=True)
class PrepSettings:
    """Everything that decides a prepared mesh; stored in model metadata so inference matches training.

    work_faces: simplify meshes with more triangles than this; None never simplifies.
    features: the feature settings; levels, n_neighbours, seed: the pyramid's settings."""

    work_faces: int | None = DEFAULT_WORK_FACES
    features: FeatureSettings = field(default_factory=FeatureSettings)
    levels: int = 10
    n_neighbours: int = 8
    seed: int = 0

    def __post_init__(self):
        if self.work_faces is not None and (int(self.work_faces) != self.work_faces or self.work_faces < 4):
            raise ValueError(f"work_faces must be None or an integer >= 4, got {self.work_faces!r}")
        if not isinstance(self.features, FeatureSettings):
            raise ValueError(f"features must be a FeatureSettings, got {type(self.features).__name__}")

    def to_dict(self) -> dict:
        return {
            "work_faces": None if self.work_faces is None else int(self.work_faces),
            "features": self.features.to_dict(),
            "levels": int(self.levels),
            "n_neighbours": int(self.n_neighbours),
            "seed": int(self.seed),
        }

    @classmethod
    def from_dict(cls, data: dict) -> PrepSettings:
        """The inverse of `to_dict`; missing keys take their defaults, unknown keys raise ValueError."""
        if not isinstance(data, dict):
            raise ValueError(f"preparation settings must be a JSON object, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown preparation settings: {', '.join(map(repr, unknown))}")
        values = dict(data)
        if "features" in values:
            if not isinstance(values["features"], dict):
                raise ValueError("preparation settings: 'features' must be a JSON object")
            values["features"] = FeatureSettings.from_dict(values["features"])
        return cls(**values)


def variant_settings(settings: PrepSettings, k: int) -> PrepSettings:
    """Preparation variant k of ``settings`` (k = 0: ``settings`` itself): `variant_work_faces` triangles
    and pyramid seed k, i.e. another simplification and coarsening of the same mesh. Training draws one of
    variants 0..augment-1 per shape and epoch; inference may average over them (`pipeline.segment`)."""
    if k == 0:
        return settings
    return dataclasses.replace(settings, work_faces=variant_work_faces(settings.work_faces, k), seed=k)


@dataclass(frozen=True, eq=False)
class PreparedMesh:
    """A mesh ready for the network.

    mesh: the input mesh (F triangles) with split vertices joined, triangles oriented, the whole centred
    and scaled, and vertex noise smoothed (`repair.merge_coincident_vertices`, `repair.orient_faces`,
    `repair.normalise_placement`, `denoise`); triangle order is always the input's, coordinates are not; work_mesh:
    what features and pyramid were computed on (F_work);
    to_work: (F,) int64 work triangle standing for each input triangle; features: (F_work, C) float32
    (`features.channel_names(settings.features)`: the 95, then any extra groups);
    pyramid: the work mesh's pyramid; simplified: whether work_mesh differs from mesh (`subdivided`: because
    the mesh had too few triangles); warning: what was
    joined, reversed or smoothed, and why a mesh that needed simplifying was used as it is, in one line (else
    None); seconds: {"simplify", "features", "pyramid"}."""

    mesh: Mesh
    work_mesh: Mesh
    to_work: np.ndarray
    features: np.ndarray
    pyramid: Pyramid
    settings: PrepSettings
    simplified: bool
    warning: str | None = None
    seconds: dict = field(default_factory=dict)

    @property
    def subdivided(self) -> bool:
        """Whether the work mesh was made by subdividing the mesh (one under half the work faces), so it has
        more triangles than the mesh: a mesh of few triangles."""
        return self.work_mesh.n_faces > self.mesh.n_faces


# -- simplification --------------------------------------------------------------------------------
def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop triangles with a repeated corner and vertices no triangle uses (the feature code's geodesics
    need every vertex on the surface)."""
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    used, new_faces = np.unique(faces.reshape(-1), return_inverse=True)
    return vertices[used], new_faces.reshape(-1, 3).astype(np.int64)


def nearest_work_faces(mesh: Mesh, work_mesh: Mesh) -> np.ndarray:
    """to_work  # (F,) int64: for each triangle of ``mesh``, the ``work_mesh`` triangle with the nearest
    centroid."""
    _, index = cKDTree(work_mesh.face_centroids).query(mesh.face_centroids, workers=-1)  # exact, any thread count
    return np.asarray(index, dtype=np.int64)


def _check_simplified(mesh: Mesh, work_mesh: Mesh, to_work: np.ndarray) -> str | None:
    """Why a decimated mesh is unusable, or None when it is fine."""
    if work_mesh.n_faces < 4:
        return f"decimation left {work_mesh.n_faces} triangles"
    area_ratio = work_mesh.total_area / max(mesh.total_area, 1e-300)
    if abs(area_ratio - 1.0) > AREA_TOLERANCE:
        return f"decimation changed the surface area by {100 * (area_ratio - 1):+.0f}%"
    diag = float(np.linalg.norm(np.ptp(mesh.vertices[mesh.used_vertices], axis=0)))
    gap = np.linalg.norm(mesh.face_centroids - work_mesh.face_centroids[to_work], axis=1).max()
    if diag > 0 and gap > MAX_GAP * diag:
        return f"decimation lost a part (a triangle {gap / diag:.0%} of the diagonal from the simplified surface)"
    return None


def subdivide(mesh: Mesh) -> Mesh:
    """Midpoint subdivision: each triangle (a, b, c) into 4, with one new vertex on each edge (shared by the
    triangles on it, so the result is as connected as the input) and the same winding; (4F, 3) faces."""
    edges = mesh.edges
    midpoint = mesh.n_vertices + mesh.face_edges  # (F, 3) the vertex on sides ab, bc, ca
    a, b, c = mesh.faces.T
    ab, bc, ca = midpoint.T
    faces = np.concatenate([np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]])
    vertices = np.r_[mesh.vertices, mesh.vertices[edges].mean(axis=1)]
    return Mesh(vertices=vertices, faces=faces, source_face=np.tile(mesh.source_face, 4),
                n_source_faces=mesh.n_source_faces, path=mesh.path)


def _used_as_is(n_faces: int, work_faces: int | None) -> bool:
    """Whether a mesh of ``n_faces`` triangles is its own work mesh: no work_faces, or from half of it to it."""
    return work_faces is None or work_faces // 2 <= n_faces <= work_faces


def _decimate(points: np.ndarray, faces: np.ndarray, target: int, agg: float) -> tuple[np.ndarray, np.ndarray]:
    """fast_simplification of (P, 3) points and (T, 3) faces (more than ``target``) to about ``target``
    triangles: (points (P', 3) float64, faces (T', 3) int64)."""
    import fast_simplification

    points, out = fast_simplification.simplify(points, faces, target_reduction=1.0 - target / faces.shape[0], agg=agg)
    return np.asarray(points, dtype=np.float64), np.asarray(out, dtype=np.int64).reshape(-1, 3)


def cluster_vertices(mesh: Mesh, n_faces: int, joined: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering (Rossignac and Borrel) of ``mesh`` to roughly ``n_faces`` triangles, the cheap first
    step of a big mesh's simplification: (points (P, 3) float64, faces (T, 3) int64).

    Space is cut into cubes sized so that the surface crosses about n_faces / 2 of them; the vertices of a
    cube become one point, at their area-weighted mean, but only where edges inside that cube join them: two
    sheets through one cube (the sides of a thin part, fingers that nearly touch) stay apart, so the
    surface keeps its topology at the scale of the cubes. Triangles left with fewer than three points go,
    and so does a triangle on the same three points as an earlier one; so does a part thinner than a cube
    (`simplify` checks for that). Points no triangle uses are dropped (the decimator stops short of its
    target with them). ``joined`` (J, 2): vertex pairs that count as edges too (`Mesh.vertex_contacts`: parts
    that touch are joined where they touch)."""
    import scipy.sparse.csgraph

    vertices = mesh.vertices
    used = vertices if mesh.used_vertices.size == mesh.n_vertices else vertices[mesh.used_vertices]
    size = np.sqrt(mesh.total_area / max(n_faces / 2.0, 1.0))
    if not (size > 0 and np.isfinite(size)):  # no surface to size cubes by: nothing is clustered
        return _compact(vertices, mesh.faces)
    low = used.min(axis=0)
    extent = np.floor((used.max(axis=0) - low) / size).astype(np.int64) + 1
    # a vertex no triangle uses may lie anywhere: clipped into the grid, it joins nothing (it is on no edge)
    cube = np.clip(np.floor((vertices - low) / size), 0, extent - 1).astype(np.int64)  # (V, 3)
    edges = mesh.edges if joined is None else np.concatenate([mesh.edges, joined])
    if float(np.prod(extent.astype(np.float64))) < 2.0 ** 62:  # each cube one int64
        cube = (cube[:, 0] * extent[1] + cube[:, 1]) * extent[2] + cube[:, 2]
        inside = edges[cube[edges[:, 0]] == cube[edges[:, 1]]]
    else:  # a grid too long for one int64 key (a needle of a mesh)
        inside = edges[(cube[edges[:, 0]] == cube[edges[:, 1]]).all(axis=1)]
    n_points, point = scipy.sparse.csgraph.connected_components(
        scipy.sparse.coo_matrix((np.ones(inside.shape[0]), (inside[:, 0], inside[:, 1])),
                                shape=(mesh.n_vertices, mesh.n_vertices)), directed=False)
    weight = mesh.vertex_areas + 1e-300  # a vertex of degenerate triangles alone still has a place
    total = np.bincount(point, weight, minlength=n_points)
    points = np.stack([np.bincount(point, weight * vertices[:, k], minlength=n_points) for k in range(3)], axis=1)
    points /= total[:, None]
    # int64: csgraph's labels are int32, and the triangles' keys below are products of three point ids
    faces = point.astype(np.int64)[mesh.faces]
    # most triangles collapse (a cube holds several): dropped before the search for repeated ones
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    corners = np.sort(faces, axis=1)
    if float(n_points) ** 3 < 2.0 ** 62:
        _, first = np.unique((corners[:, 0] * n_points + corners[:, 1]) * n_points + corners[:, 2], return_index=True)
    else:
        _, first = np.unique(corners, axis=0, return_index=True)
    return _compact(points, faces[np.sort(first)])


def size_spread(mesh: Mesh) -> float:
    """How uneven the triangles' sizes are: the ratio of the upper to the lower quartile of sqrt(triangle
    area), each triangle weighed by its area (so 1.0 for a mesh of equal triangles, 2.0 for one whose half
    was midpoint-subdivided)."""
    area = mesh.face_areas
    order = np.argsort(area)
    share = np.cumsum(area[order])
    share /= max(share[-1], 1e-300)
    lower, upper = area[order][np.searchsorted(share, [0.25, 0.75]).clip(0, area.size - 1)]
    return float(np.sqrt(upper / lower)) if lower > 0 else float("inf")


def _ways(mesh: Mesh, work_faces: int) -> list[str]:
    """What `simplify` decimates for ``mesh``, in the order it tries them: "whole"; below CLUSTER_MIN_FACES
    triangles, "evened" (clustered to EVEN_FACTOR x work_faces, touching parts joined where they touch)
    before it for an uneven mesh (`size_spread` over UNEVEN_SPREAD) of at least EVEN_MIN_FACTOR x work_faces
    and for a mesh of parts that touch (`Mesh.vertex_contacts`: its work mesh is then one surface); from
    4 x CLUSTER_FACTOR x work_faces (a cube then holds several triangles), "clustered" (to CLUSTER_FACTOR x
    work_faces), first from CLUSTER_MIN_FACES."""
    n_faces = mesh.n_faces
    if n_faces >= CLUSTER_MIN_FACES:
        return ["clustered", "whole"]
    uneven = n_faces >= EVEN_MIN_FACTOR * work_faces and size_spread(mesh) > UNEVEN_SPREAD
    ways = ["evened", "whole"] if uneven or mesh.vertex_contacts[0].shape[0] else ["whole"]
    return ways + ["clustered"] if n_faces >= 4 * CLUSTER_FACTOR * work_faces else ways


def simplify(mesh: Mesh, work_faces: int) -> tuple[Mesh, np.ndarray, str | None]:
    """Bring ``mesh`` to about ``work_faces`` triangles: decimate a larger one; subdivide one under half of
    ``work_faces`` (`subdivide`, repeated) until it is at least half, then decimate what is above.

    A mesh of at least 4 x CLUSTER_FACTOR x work_faces triangles (so that a cube holds several of them) can
    also be brought to CLUSTER_FACTOR times work_faces by `cluster_vertices` and then decimated: from
    CLUSTER_MIN_FACES that comes first, and the whole mesh is decimated only when no decimation of the
    clustered one passes the checks (a thin part was lost); below, it comes after the whole mesh's
    decimation, where that stops far short of work_faces (split flat parts of a CAD file stall the
    decimator). Below CLUSTER_MIN_FACES, an uneven mesh of at least EVEN_MIN_FACTOR x work_faces, or one of
    parts that touch, is first clustered to EVEN_FACTOR x work_faces, so that the work mesh's density is even
    (see EVEN_FACTOR) and touching parts are one surface, and decimated whole only when that fails the
    checks.

    Returns (work_mesh, to_work (F,) int64, problem): ``problem`` is None on success; otherwise it says why
    decimation failed and work_mesh is ``mesh`` itself with the identity map."""
    identity = np.arange(mesh.n_faces, dtype=np.int64)
    if _used_as_is(mesh.n_faces, work_faces):
        return mesh, identity, None
    source = mesh
    while _under_half(mesh.n_faces, work_faces):
        mesh = subdivide(mesh)
    if mesh.n_faces <= work_faces:
        return mesh, nearest_work_faces(source, mesh), None
    problem = None
    ways = _ways(mesh, work_faces)
    for k, way in enumerate(ways):
        if way == "whole":
            points_in, faces_in = mesh.vertices, mesh.faces
        else:
            if way == "evened":
                points_in, faces_in = cluster_vertices(mesh, EVEN_FACTOR * work_faces, mesh.vertex_contacts[0])
            else:
                points_in, faces_in = cluster_vertices(mesh, CLUSTER_FACTOR * work_faces)
        for agg in _AGGRESSIVENESS:
            try:
                points, faces = _decimate(points_in, faces_in, work_faces, agg)
                # the decimator's rounds can run out before the target: a clustered mesh gets one more call;
                # the whole mesh's result stays what the development set's work meshes were
                if way != "whole" and faces.shape[0] > 1.25 * work_faces:
                    points, faces = _decimate(points, faces, work_faces, agg)
                stopped = faces.shape[0] > 1.25 * work_faces
                if stopped:
                    problem = f"decimation stopped at {faces.shape[0]:,} triangles"
                if stopped and way == "whole" and k + 1 < len(ways):
                    break  # a gentler round would stop shorter still: the clustered mesh comes next
                if stopped and way != "whole":
                    continue
                if not np.all(np.isfinite(points)):
                    problem = "decimation produced non-finite coordinates"
                    continue
                points, faces = _compact(points, faces)
                work_mesh = from_arrays(points, faces, path=mesh.path)
            except Exception as exc:  # the compiled decimator and from_arrays each raise their own kinds
                problem = f"decimation failed ({type(exc).__name__}: {exc})"
                continue
            to_work = nearest_work_faces(source, work_mesh)
            problem = _check_simplified(source, work_mesh, to_work)
            if problem is None:
                return work_mesh, to_work, None
    return source, identity, problem


def _under_half(n_faces: int, work_faces: int | None) -> bool:
    """Whether a surface of ``n_faces`` triangles is subdivided to reach ``work_faces`` (`simplify`)."""
    return work_faces is not None and n_faces < work_faces // 2


def subdivides(mesh: Mesh, work_faces: int | None) -> bool:
    """Whether `prepare_mesh` will subdivide ``mesh``, as `repair_mesh` gives it, to reach ``work_faces``
    (the `PreparedMesh.subdivided` it will make), known before the simplification runs: its surface
    (`repair.surface_of`, kept for the preparation) has fewer than half of them."""
    return _under_half(surface_of(mesh).mesh.n_faces, work_faces)


def work_mesh_for(mesh: Mesh, work_faces: int | None, use_cache: bool = True) -> tuple[Mesh, np.ndarray, str | None]:
    """`simplify` of ``mesh``'s surface (`repair.surface_of`: T-junction cracks closed, repeated triangles,
    triangles with a repeated corner, debris and hidden parts left out), through the disk cache (kind
    "work_mesh", keyed by the content hash and work_faces); each input triangle maps where the surface
    triangle it stands for does. A failed simplification is not cached (it is fast to find again and warns
    each time), and gives the surface unsimplified."""
    surface = surface_of(mesh)
    if surface.mesh is not mesh:
        work_mesh, to_work, problem = _simplified(surface.mesh, work_faces, use_cache)
        return work_mesh, to_work[surface.stands_for], problem
    return _simplified(mesh, work_faces, use_cache)


def _simplified(mesh: Mesh, work_faces: int | None, use_cache: bool) -> tuple[Mesh, np.ndarray, str | None]:
    """`simplify` of a mesh that is its own surface, through the disk cache (`work_mesh_for`)."""
    identity = np.arange(mesh.n_faces, dtype=np.int64)
    if _used_as_is(mesh.n_faces, work_faces):
        return mesh, identity, None
    # no version bump for subdividing: meshes under work_faces / 2 had no cache entry before
    key_parts = ("work_mesh", PREPARE_VERSION, mesh.content_hash, int(work_faces))
    ways = _ways(mesh, work_faces)
    if ways != ["whole"]:  # simplified otherwise since clustering came: a key of its own, the others stay
        key_parts += ("+".join(ways),)
    key = cache.make_key(*key_parts)
    if use_cache:
        entry = cache.load("work_mesh", key)
        if entry is not None:
            try:
                work_mesh = from_arrays(entry["vertices"], entry["faces"], path=mesh.path)
                to_work = np.asarray(entry["to_work"], dtype=np.int64)
                if to_work.shape == (mesh.n_faces,) and to_work.min() >= 0 and to_work.max() < work_mesh.n_faces:
                    return work_mesh, to_work, None
            except (KeyError, ValueError):
                pass
    work_mesh, to_work, problem = simplify(mesh, int(work_faces))
    if problem is None and use_cache:
        cache.save("work_mesh", key, {"vertices": work_mesh.vertices, "faces": work_mesh.faces, "to_work": to_work})
    return work_mesh, to_work, problem


# -- the preparation -------------------------------------------------------------------------------
def denoise(mesh: Mesh) -> tuple[Mesh, str | None]:
    """``mesh`` with its vertex noise smoothed away when `repair.is_noisy` says it has some, and what was
    done (None when nothing was).

    Taubin steps (`repair.taubin_smooth`) in blocks of `SMOOTHING_BLOCK` until the offsets of neighbouring
    vertices agree (`repair.offset_correlation` >= `SMOOTHED_CORRELATION`), at most
    `SMOOTHING_MAX_STEPS`; then, on a mesh of more than `SMOOTHING_SCALE_FACES` triangles, one
    `repair.implicit_smooth` step of time F / SMOOTHING_SCALE_FACES, which reaches as far as that many
    Taubin steps would not. On noisy copies of PSB shapes this brings back the category and nearly the clean
    file's accuracy (BENCHMARKS.md, "Meshes from elsewhere", "Vertex noise"). No development mesh is noisy
    by the rule, so the development set and the bundled models see no change."""
    if not is_noisy(mesh):
        return mesh, None
    steps, smoothed = 0, mesh
    while steps < SMOOTHING_MAX_STEPS:
        smoothed = taubin_smooth(smoothed, SMOOTHING_BLOCK)
        steps += SMOOTHING_BLOCK
        if offset_correlation(smoothed) >= SMOOTHED_CORRELATION:
            break
    how = f"{steps} Taubin steps"
    spread = mesh.n_faces / SMOOTHING_SCALE_FACES
    if spread > 1:
        smoothed = implicit_smooth(smoothed, spread)
        how += f" and an implicit step over {np.sqrt(spread):.0f} edges"
    return smoothed, (f"smoothed vertex noise with {how} (median angle between neighbouring "
                      f"triangles {median_normal_angle(mesh):.0f} -> {median_normal_angle(smoothed):.0f} degrees)")


# Mesh objects do not change, so their repairs are kept while they live (weakly: the memo never keeps a
# mesh alive): the command line repairs its mesh while the models load, and a second preparation of the
# same mesh (training's augmentation variants, another category, the viewer's Segment again) repairs
# nothing again. A repaired mesh is its own repair, so the variants of a segmentation skip it too.
_repairs: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def repair_mesh(mesh: Mesh, cancel=None) -> tuple[Mesh, tuple[str, ...]]:
    """(the mesh with split vertices joined, windings oriented, placed, and vertex noise smoothed away,
    then placed again, and one note for each repair that changed something) (`repair.merge_coincident_vertices`,
    `repair.orient_faces`, `repair.normalise_placement`, `denoise`); ``mesh`` itself and no notes where no
    repair changes it (every PSB mesh). Kept per Mesh object while it lives. Raises `MeshError` for a mesh
    of no area and `Cancelled` when ``cancel()`` is true between the repairs."""
    known = _repairs.get(mesh)
    if known is not None:
        repaired, notes = known
        return (mesh if repaired is None else repaired), notes
    where = mesh.path or "<array mesh>"
    if not mesh.total_area > 0:  # a point or a segment: no surface for features, pyramid or graph cut
        raise MeshError(f"{where}: every triangle has zero area (the vertices lie on a line or at one point); "
                        "there is no surface to segment")
    notes = []
    joined = merge_coincident_vertices(mesh)
    _check_cancel(cancel)
    if joined is not mesh:
        n_joined = mesh.used_vertices.size - joined.n_vertices
        notes.append(f"joined {n_joined:,} duplicate vertices (a surface split at seams, or a triangle soup)")
    welded = weld_close_vertices(joined)
    _check_cancel(cancel)
    if welded is not joined:
        n_welded = joined.used_vertices.size - welded.used_vertices.size
        notes.append(f"welded {n_welded:,} border vertices to others a hair away (within "
                     f"{WELD_SHARE:.0%} of an edge's length: seams whose two sides were written apart)")
        joined = welded
    oriented = orient_faces(joined)
    _check_cancel(cancel)
    if oriented is not joined:
        # a repeat wound as its twin is the other side of a double-sided file, said below, not a winding fixed
        reversed_ = np.any(oriented.faces != joined.faces, axis=1) & ~surface_of(joined).left_out
        if reversed_.any():
            notes.append(f"reversed {int(reversed_.sum()):,} of {mesh.n_faces:,} triangles to one outward winding")
    left_out = _left_out_note(surface_of(oriented).why_left_out)
    if left_out is not None:
        notes.append(left_out)
    placed = normalise_placement(oriented)
    # in the placed frame, so that a clean mesh's face adjacency, built for the test, serves the graph cut
    smoothed, smoothing = denoise(placed)
    _check_cancel(cancel)
    if smoothing is not None:
        notes.append(smoothing)
        placed = normalise_placement(smoothed)  # smoothing changes the area a noisy surface had
    # the value never holds its own key (that would keep the mesh alive)
    _repairs[mesh] = (None if placed is mesh else placed, tuple(notes))
    if placed is not mesh:
        _repairs[placed] = (None, ())
    return placed, tuple(notes)


def _left_out_note(why: np.ndarray) -> str | None:
    """What `repair.surface_of` left out, from its (F,) `Surface.why_left_out`, in a few words (None: nothing)."""
    counts = np.bincount(why, minlength=5)
    parts = [f"{counts[kind]:,} {what}" for kind, what in (
        (REPEAT, "repeated triangles (a double-sided export, or faces written twice)"),
        (REPEATED_CORNER, "triangles with a repeated corner"),
        (DEBRIS, f"triangles of specks apart from the surface (parts under {DEBRIS_SHARE:.1%} of the area)"),
        (ENCLOSED, "triangles of parts hidden inside a closed part (a hollowed model's inner wall, parts "
                   "modelled inside another)"))
        if counts[kind]]
    if not parts:
        return None
    return f"left out {', '.join(parts)}: each takes the label of the surface where it lies"


def _check_cancel(cancel) -> None:
    if cancel is not None and cancel():
        raise Cancelled("cancelled")


def prepare_mesh(mesh: Mesh, settings: PrepSettings = PrepSettings(), progress=None, cancel=None,
                 use_cache: bool = True) -> PreparedMesh:
    """Repair (`repair_mesh`: join split vertices, orient, place, smooth away vertex noise; kept per mesh),
    simplify (when needed), then features and pyramid of the work mesh, all through the cache.

    progress(stage, fraction) is called with stage "features" (simplification counts as part of it) and
    "pyramid"; cancel() is checked before and after each step (each repair, the simplification) and inside
    the feature computation (per chunk of targets), and raises `Cancelled` when True."""
    if not isinstance(mesh, Mesh):
        raise ValueError(f"prepare_mesh expects a Mesh, got {type(mesh).__name__}")

    def report(stage, fraction):
        if progress is not None:
            progress(stage, fraction)

    seconds = {}
    _check_cancel(cancel)
    report("features", 0.0)
    t0 = time.perf_counter()
    where = mesh.path or "<array mesh>"
    mesh, notes = repair_mesh(mesh, cancel)
    notes = list(notes)
    work_mesh, to_work, problem = work_mesh_for(mesh, settings.work_faces, use_cache=use_cache)
    seconds["simplify"] = time.perf_counter() - t0
    if problem is not None:
        notes.append(f"using all {mesh.n_faces} triangles unsimplified: {problem}")
    n_on_surface = mesh.n_faces - int(surface_of(mesh).left_out.sum())  # a double-sided file is its one side
    if n_on_surface < FEW_TRIANGLES:
        in_file = f" on its surface ({mesh.n_faces:,} in the file)" if n_on_surface < mesh.n_faces else ""
        notes.append(f"only {n_on_surface:,} triangle{'s' if n_on_surface != 1 else ''}{in_file}, fewer than the "
                     f"{FEW_TRIANGLES:,} below which the labels lose accuracy fast: they say little about "
                     "such a mesh")
    frames = piece_frames(work_mesh)  # read on the work mesh, where it costs nothing
    n_pieces = 1 if frames is None else np.unique(frames).size
    if n_pieces > 1:
        notes.append(f"in {n_pieces} pieces apart from each other, each over {PIECE_SHARE:.0%} of the area: they "
                     "are segmented as one shape, of one category, at the resolution of one; if they are separate "
                     "objects, segment each on its own for the best labels")
    warning = f"{where}: {'; '.join(notes)}" if notes else None
    if warning is not None:
        warnings.warn(warning, PreparationWarning, stacklevel=2)
    _check_cancel(cancel)
    report("features", 0.1)
    t0 = time.perf_counter()
    def feature_progress(fraction):  # raising here cancels the computation and caches nothing
        _check_cancel(cancel)
        report("features", 0.1 + 0.89 * fraction)  # 1.0 is reported once, below

    features = mesh_features(work_mesh, settings.features, use_cache=use_cache, progress=feature_progress)
    seconds["features"] = time.perf_counter() - t0
    n_channels = len(channel_names(settings.features))
    if features.shape != (work_mesh.n_faces, n_channels):
        raise ValueError(f"features must be ({work_mesh.n_faces}, {n_channels}), got {features.shape}")
    report("features", 1.0)
    _check_cancel(cancel)
    report("pyramid", 0.0)
    t0 = time.perf_counter()
    pyramid = mesh_pyramid(work_mesh, levels=settings.levels, n_neighbours=settings.n_neighbours,
                           seed=settings.seed, use_cache=use_cache)
    seconds["pyramid"] = time.perf_counter() - t0
    limit = max(MIN_NODE_LIMIT, NODES_PER_FACE_LIMIT * work_mesh.n_faces)
    if pyramid.h > limit:
        raise MeshError(f"{where}: {mesh.n_faces} triangles in {work_mesh.n_components} "
                        f"separate parts give a graph pyramid of {pyramid.h} nodes (at most {limit}): too "
                        "fragmented to segment; join or remove the small parts")
    report("pyramid", 1.0)
    _check_cancel(cancel)
    return PreparedMesh(mesh=mesh, work_mesh=work_mesh, to_work=to_work, features=features, pyramid=pyramid,
                        settings=settings, simplified=work_mesh is not mesh, warning=warning, seconds=seconds)


# -- carrying values between the input and the work mesh --------------------------------------------
def work_labels(prepared: PreparedMesh, labels: np.ndarray) -> np.ndarray:
    """labels  # (F,) int64 per input triangle (-1 = unlabelled)  ->  (F_work,) int64 on the work mesh.

    Each work triangle takes the label with the most input-triangle area mapped to it; a work triangle
    that no input triangle maps to takes the label of the nearest input triangle; one mapped only by
    unlabelled triangles stays -1."""
    mesh, work_mesh, to_work = prepared.mesh, prepared.work_mesh, prepared.to_work
    labels = np.asarray(labels)
    if labels.shape != (mesh.n_faces,) or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels must be an integer array of shape ({mesh.n_faces},), "
                         f"got {labels.shape} {labels.dtype}")
    labels = labels.astype(np.int64)
    if not prepared.simplified:
        return labels.copy()
    n_work = work_mesh.n_faces
    n_labels = int(labels.max()) + 1 if labels.size else 0
    out = np.full(n_work, -1, dtype=np.int64)
    known = labels >= 0
    if n_labels > 0 and known.any():
        # tiny weight floor: degenerate (zero-area) triangles still vote when they are all there is
        weight = mesh.face_areas[known] + 1e-12 * max(mesh.total_area / mesh.n_faces, 1e-300)
        votes = np.bincount(to_work[known] * n_labels + labels[known], weights=weight,
                            minlength=n_work * n_labels).reshape(n_work, n_labels)
        voted = votes.max(axis=1) > 0
        out[voted] = votes[voted].argmax(axis=1)
    orphan = np.ones(n_work, dtype=bool)
    orphan[to_work] = False
    if orphan.any():
        _, nearest = cKDTree(mesh.face_centroids).query(work_mesh.face_centroids[orphan])
        out[orphan] = labels[nearest]
    return out


def to_input_faces(prepared: PreparedMesh, work_values: np.ndarray) -> np.ndarray:
    """Per-work-triangle values (F_work, ...) carried to every input triangle (F, ...)."""
    work_values = np.asarray(work_values)
    if work_values.shape[0] != prepared.work_mesh.n_faces:
        raise ValueError(f"expected ({prepared.work_mesh.n_faces}, ...) work-mesh values, got {work_values.shape}")
    return work_values[prepared.to_work]


def transfer_accuracy(prepared: PreparedMesh, labels: np.ndarray) -> float:
    """Area-weighted fraction of the input's labelled area that keeps its label through the round trip
    labels (F,) -> work mesh -> input triangles (`metrics.area_accuracy`; 1.0 when the mesh was not
    simplified or nothing is labelled: nothing was lost)."""
    from .metrics import area_accuracy

    labels = np.asarray(labels, dtype=np.int64)
    if not (labels >= 0).any():
        return 1.0  # nothing labelled, nothing lost
    return area_accuracy(prepared.mesh, to_input_faces(prepared, work_labels(prepared, labels)), labels)
