"""One preparation of a mesh for the network, shared by training and inference.

The network works at a fixed working resolution: a mesh with more than ``work_faces`` triangles is
simplified by quadric decimation (`fast_simplification`, compiled) before features and pyramid, and results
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
joined, windings oriented, the mesh placed in a fixed frame (`repair.normalise_placement`), and vertex noise
(a raw scan) smoothed by `denoise` (then placed again). None of them changes a PSB mesh.
"""
from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import cache
from .errors import Cancelled
from .features import FeatureSettings, channel_names, mesh_features
from .mesh import Mesh, MeshError, from_arrays
from .pyramid import Pyramid, mesh_pyramid
from .repair import (
    is_noisy,
    median_normal_angle,
    merge_coincident_vertices,
    normalise_placement,
    offset_correlation,
    orient_faces,
    taubin_smooth,
)

DEFAULT_WORK_FACES = 4000
PREPARE_VERSION = 2  # bump when the simplification or the correspondence changes: it keys the cache
# (2: meshes are simplified in `repair.normalise_placement`'s frame)
AREA_TOLERANCE = 0.05  # the work mesh's total area may differ from the input's by this fraction
MAX_GAP = 0.08  # no input centroid farther than this fraction of the bbox diagonal from its work triangle
_AGGRESSIVENESS = (7.0, 3.0, 1.0)  # fast_simplification's ``agg``: tried in order until one passes
# Meshes from this many triangles are decimated in two halves at once (`decimate_in_pieces`), each half to
# PIECE_FACTOR times its share of work_faces, then joined and decimated to work_faces; below it (every PSB
# mesh) the whole mesh is decimated in one call as before. BENCHMARKS.md, "Big meshes".
PIECES_MIN_FACES = 400_000
PIECE_FACTOR = 4.0
# A safety net: the pyramid joins separate components by proximity edges, so h stays proportional to the
# face count even for a triangle soup (BENCHMARKS.md, "Graph pyramid"); a pyramid far larger than the mesh would
# run the network out of memory, so refuse it with a clear error rather than crash.
MIN_NODE_LIMIT = 524_288  # the first stage then gathers (h, 9, 95) floats = 1.8 GB
NODES_PER_FACE_LIMIT = 8
# `denoise`: Taubin steps in blocks of SMOOTHING_BLOCK until neighbouring offsets agree as on a clean mesh
SMOOTHING_BLOCK = 5
SMOOTHING_MAX_STEPS = 40
SMOOTHED_CORRELATION = 0.85  # below a clean PSB mesh's usual correlation (BENCHMARKS.md, "Meshes from elsewhere")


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
            raise ValueError(f"unknown preparation settings: {', '.join(unknown)}")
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
    pyramid: the work mesh's pyramid; simplified: whether work_mesh differs from mesh; warning: what was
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


def halves(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Two sets of triangle ids (each sorted) that split ``mesh`` in two of nearly equal face counts: by the
    median of the centroids along the longest side of their bounding box."""
    centroids = mesh.face_centroids
    axis = int(np.argmax(np.ptp(centroids, axis=0)))
    first = np.zeros(mesh.n_faces, dtype=bool)
    first[np.argpartition(centroids[:, axis], mesh.n_faces // 2)[: mesh.n_faces // 2]] = True
    return np.flatnonzero(first), np.flatnonzero(~first)


def _decimate(vertices: np.ndarray, faces: np.ndarray, target: int, agg: float,
              preserve_border: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """fast_simplification of (V, 3) vertices and (F, 3) faces to about ``target`` triangles: (points (P, 3)
    float64, faces (T, 3) int64). With ``preserve_border`` no vertex of an open border moves or goes."""
    import fast_simplification

    points, out = fast_simplification.simplify(vertices, faces, target_count=min(int(target), faces.shape[0]),
                                               agg=agg, preserve_border=preserve_border)
    return np.asarray(points, dtype=np.float64), np.asarray(out, dtype=np.int64).reshape(-1, 3)


def _piece(mesh: Mesh, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of the triangles ``ids`` of ``mesh`` alone, their vertices renumbered in order."""
    faces = mesh.faces[ids]
    used = np.zeros(mesh.n_vertices, dtype=bool)
    used[faces.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    return mesh.vertices[used], remap[faces]


# The helper process of `_Helper`: a bare interpreter with numpy and fast_simplification only (no torch, no
# Qt: spawned, never forked from a process with threads). It reads the target, agg and the path of an .npy
# pair (vertices, faces; the path last, it may hold spaces) as one line from stdin, decimates with the border
# kept and writes the result (points, faces) to stdout as two .npy arrays.
_HELPER_SOURCE = """
import io
import sys
sys.path = [p for p in sys.path if p not in ('', '.')]
import numpy as np
import fast_simplification
from numpy.lib import format as npy
target, agg, path = sys.stdin.readline().rstrip('\\n').split(' ', 2)
with open(path, 'rb') as f:
    vertices, faces = npy.read_array(f), npy.read_array(f)
points, out = fast_simplification.simplify(vertices, faces, target_count=min(int(target), faces.shape[0]),
                                           agg=float(agg), preserve_border=True)
answer = io.BytesIO()  # numpy writes to a real file by its descriptor and position: a pipe has none
npy.write_array(answer, np.asarray(points, dtype=np.float64))
npy.write_array(answer, np.asarray(out, dtype=np.int64).reshape(-1, 3))
sys.stdout.buffer.write(answer.getvalue())
sys.stdout.buffer.flush()
"""


class _Helper:
    """A second process that decimates one piece while this one decimates the other (fast_simplification
    holds the GIL and keeps its mesh in globals, so a thread cannot share the work). Started before it is
    needed (`prepare_mesh` starts it before the repairs), so that its interpreter is up by then; `start`
    hands it a piece, `result` gives its (points, faces), or None when it could not run or failed (the
    caller then decimates that piece itself, to the same result)."""

    def __init__(self):
        import os
        import subprocess
        import sys
        import tempfile

        self.proc, self.dir = None, None
        if getattr(sys, "frozen", False) or not sys.executable:  # no plain interpreter to start
            return
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        try:
            self.dir = tempfile.TemporaryDirectory(prefix="sfcn-decimate-")
            self.proc = subprocess.Popen([sys.executable, "-c", _HELPER_SOURCE], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
        except OSError:
            self.close()

    def start(self, vertices: np.ndarray, faces: np.ndarray, target: int, agg: float) -> bool:
        """Hand it a piece; False when it is not running (then nothing was handed)."""
        if self.proc is None:
            return False
        from pathlib import Path

        from numpy.lib import format as npy

        try:
            path = Path(self.dir.name) / "piece.npy"
            with open(path, "wb") as f:
                npy.write_array(f, np.ascontiguousarray(vertices, dtype=np.float64))
                npy.write_array(f, np.ascontiguousarray(faces, dtype=np.int64))
            self.proc.stdin.write(f"{int(target)} {float(agg)!r} {path}\n".encode())
            self.proc.stdin.close()
            return True
        except OSError:  # it died already (a broken pipe), or the disk is full
            self.close()
            return False

    def result(self) -> tuple[np.ndarray, np.ndarray] | None:
        if self.proc is None:
            return None
        import io

        from numpy.lib import format as npy

        try:
            answer = io.BytesIO(self.proc.stdout.read())  # small: the piece decimated
            status = self.proc.wait()
            points, faces = npy.read_array(answer), npy.read_array(answer)
        except (OSError, ValueError, EOFError):  # it died half way: a short or missing answer
            status, points, faces = 1, None, None
        finally:
            self.close()
        if status != 0 or points.ndim != 2 or points.shape[1:] != (3,) or faces.ndim != 2 or faces.shape[1:] != (3,):
            return None
        return points, faces

    def close(self) -> None:
        """Stop it (when still running) and remove its file; safe to call twice."""
        if self.proc is not None:
            for stream in (self.proc.stdin, self.proc.stdout):
                try:
                    stream.close()
                except OSError:
                    pass
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            self.proc = None
        if self.dir is not None:
            self.dir.cleanup()
            self.dir = None


def decimate_in_pieces(mesh: Mesh, target: int, agg: float,
                       helper: bool | _Helper = True) -> tuple[np.ndarray, np.ndarray]:
    """Decimation of a big mesh on two cores: each of its `halves` decimated alone to PIECE_FACTOR times
    its share of ``target`` with its open border kept (the second half in a helper process at the same time:
    ``helper`` True starts one, a `_Helper` is one started earlier, used up here), the two joined at the cut
    (whose vertices neither moved), then decimated as a whole to ``target``. Returns (points (P, 3) float64,
    faces (T, 3) int64), the same with or without the helper (when it fails, its half is decimated here)."""
    second_process = helper if isinstance(helper, _Helper) else _Helper() if helper else None
    try:
        pieces = [_piece(mesh, ids) for ids in halves(mesh)]
        shares = [max(4, int(round(PIECE_FACTOR * target * f.shape[0] / mesh.n_faces))) for _, f in pieces]
        handed = second_process is not None and second_process.start(*pieces[1], shares[1], agg)
        first = _decimate(*pieces[0], shares[0], agg, preserve_border=True)
        second = second_process.result() if handed else None
    finally:
        if second_process is not None:
            second_process.close()
    if second is None:
        second = _decimate(*pieces[1], shares[1], agg, preserve_border=True)
    points = np.concatenate([first[0], second[0]])
    faces = np.concatenate([first[1], second[1] + first[0].shape[0]])
    joined = merge_coincident_vertices(from_arrays(points, faces))
    return _decimate(joined.vertices, joined.faces, target, agg)


def simplify(mesh: Mesh, work_faces: int, helper: _Helper | None = None) -> tuple[Mesh, np.ndarray, str | None]:
    """Bring ``mesh`` to about ``work_faces`` triangles: decimate a larger one; subdivide one under half of
    ``work_faces`` (`subdivide`, repeated) until it is at least half, then decimate what is above.

    A mesh from PIECES_MIN_FACES triangles is decimated by `decimate_in_pieces` (with ``helper``, a
    `_Helper` started earlier, on the first try; the caller closes it when it is not used).

    Returns (work_mesh, to_work (F,) int64, problem): ``problem`` is None on success; otherwise it says why
    decimation failed and work_mesh is ``mesh`` itself with the identity map."""
    import fast_simplification

    identity = np.arange(mesh.n_faces, dtype=np.int64)
    if _used_as_is(mesh.n_faces, work_faces):
        return mesh, identity, None
    source = mesh
    while mesh.n_faces < work_faces // 2:
        mesh = subdivide(mesh)
    if mesh.n_faces <= work_faces:
        return mesh, nearest_work_faces(source, mesh), None
    problem = None
    for agg in _AGGRESSIVENESS:
        try:
            if mesh.n_faces >= PIECES_MIN_FACES:
                points, faces = decimate_in_pieces(mesh, work_faces, agg, helper=True if helper is None else helper)
                helper = None  # used up: a retry starts its own
            else:
                points, faces = fast_simplification.simplify(
                    mesh.vertices, mesh.faces, target_reduction=1.0 - work_faces / mesh.n_faces, agg=agg
                )
                points = np.asarray(points, dtype=np.float64)
                faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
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


def work_mesh_for(mesh: Mesh, work_faces: int | None, use_cache: bool = True,
                  helper: _Helper | None = None) -> tuple[Mesh, np.ndarray, str | None]:
    """`simplify` through the disk cache (kind "work_mesh", keyed by the content hash and work_faces).
    A failed simplification is not cached (it is fast to find again and warns each time). ``helper``: as
    `simplify` takes it."""
    identity = np.arange(mesh.n_faces, dtype=np.int64)
    if _used_as_is(mesh.n_faces, work_faces):
        return mesh, identity, None
    # no version bump for subdividing: meshes under work_faces / 2 had no cache entry before
    key_parts = ("work_mesh", PREPARE_VERSION, mesh.content_hash, int(work_faces))
    if mesh.n_faces >= PIECES_MIN_FACES:  # decimated otherwise since then: a key of its own, the others stay
        key_parts += ("pieces",)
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
    work_mesh, to_work, problem = simplify(mesh, int(work_faces), helper)
    if problem is None and use_cache:
        cache.save("work_mesh", key, {"vertices": work_mesh.vertices, "faces": work_mesh.faces, "to_work": to_work})
    return work_mesh, to_work, problem


# -- the preparation -------------------------------------------------------------------------------
def denoise(mesh: Mesh) -> tuple[Mesh, str | None]:
    """``mesh`` with its vertex noise smoothed away when `repair.is_noisy` says it has some, and what was
    done (None when nothing was).

    Taubin steps (`repair.taubin_smooth`) in blocks of `SMOOTHING_BLOCK` until the offsets of neighbouring
    vertices agree (`repair.offset_correlation` >= `SMOOTHED_CORRELATION`), at most
    `SMOOTHING_MAX_STEPS`. On noisy copies of PSB shapes this brings back the category and nearly the clean
    file's accuracy (BENCHMARKS.md, "Meshes from elsewhere"). No PSB mesh is noisy by the rule, so the
    development set and the bundled models see no change."""
    if not is_noisy(mesh):
        return mesh, None
    steps, smoothed = 0, mesh
    while steps < SMOOTHING_MAX_STEPS:
        smoothed = taubin_smooth(smoothed, SMOOTHING_BLOCK)
        steps += SMOOTHING_BLOCK
        if offset_correlation(smoothed) >= SMOOTHED_CORRELATION:
            break
    return smoothed, (f"smoothed vertex noise with {steps} Taubin steps (median angle between neighbouring "
                      f"triangles {median_normal_angle(mesh):.0f} -> {median_normal_angle(smoothed):.0f} degrees)")


def _check_cancel(cancel) -> None:
    if cancel is not None and cancel():
        raise Cancelled("cancelled")


def prepare_mesh(mesh: Mesh, settings: PrepSettings = PrepSettings(), progress=None, cancel=None,
                 use_cache: bool = True) -> PreparedMesh:
    """Join split vertices, orient, place, and smooth away vertex noise (`repair.merge_coincident_vertices`,
    `repair.orient_faces`, `repair.normalise_placement`, `denoise`, then placed again), simplify (when needed),
    then features and pyramid of the work mesh, all through the cache.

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
    if not mesh.total_area > 0:  # a point or a segment: no surface for features, pyramid or graph cut
        raise MeshError(f"{where}: every triangle has zero area (the vertices lie on a line or at one point); "
                        "there is no surface to segment")
    notes = []
    # a big mesh's helper process for the decimation (`decimate_in_pieces`) starts now, so that its
    # interpreter is up when the repairs are done
    big = settings.work_faces is not None and mesh.n_faces >= PIECES_MIN_FACES
    helper = _Helper() if big else None
    try:
        joined = merge_coincident_vertices(mesh)
        _check_cancel(cancel)
        if joined is not mesh:
            n_joined = mesh.used_vertices.size - joined.n_vertices
            notes.append(f"joined {n_joined:,} duplicate vertices (a surface split at seams, or a triangle soup)")
        oriented = orient_faces(joined)
        _check_cancel(cancel)
        if oriented is not joined:
            n_reversed = int(np.any(oriented.faces != joined.faces, axis=1).sum())
            notes.append(f"reversed {n_reversed:,} of {mesh.n_faces:,} triangles to one outward winding")
        mesh = normalise_placement(oriented)
        # in the placed frame, so that a clean mesh's face adjacency, built for the test, serves the graph cut
        smoothed, smoothing = denoise(mesh)
        _check_cancel(cancel)
        if smoothing is not None:
            notes.append(smoothing)
            mesh = normalise_placement(smoothed)  # smoothing changes the area a noisy surface had
        work_mesh, to_work, problem = work_mesh_for(mesh, settings.work_faces, use_cache=use_cache, helper=helper)
    finally:
        if helper is not None:
            helper.close()  # when it was not used (a cached work mesh, an error, a cancel), or already is
    seconds["simplify"] = time.perf_counter() - t0
    if problem is not None:
        notes.append(f"using all {mesh.n_faces} triangles unsimplified: {problem}")
    if mesh.n_faces < 2 ** settings.levels:  # the training shapes have thousands of triangles
        notes.append(f"only {mesh.n_faces:,} triangle{'s' if mesh.n_faces != 1 else ''}, fewer than the "
                     f"{2 ** settings.levels:,} slots of one coarsest node of the network's pyramid: the labels "
                     "say little about such a mesh")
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
