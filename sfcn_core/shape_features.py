"""Optional per-face channels beyond the thesis's 95: shape diameter, curvature and the heat kernel
signature (`FeatureSettings.extra`).

The thesis's features are all about where the rest of the surface lies (geodesic distances, directions);
none says how thick the part under a face is or how the surface bends there, which is what tells a limb
from a torso or a rim from a bowl (Kalogerakis et al. 2010 rank the shape diameter among their strongest
features). Both groups are invariant to rotation, translation and uniform scale.

Groups and their channels (`EXTRA_CHANNELS`):

* ``sdf`` (Shapira et al. 2008, shape diameter function): from each face centroid, rays into the shape
  along the inward normal and 4 more at 30 degrees around it (azimuths in the triangle's own frame, so
  the set turns with the mesh); a face's diameter is the median length to the first surface hit. Normals
  point outward per component (a component of negative signed volume is flipped first). Channels:
  ``sdf_log`` = log2 of the diameter over the mesh's area-weighted median diameter, and ``sdf_scaled`` =
  the diameter over sqrt(total area). A face whose rays all miss (open meshes) takes the median diameter.
* ``curvature``: discrete mean curvature (cotangent Laplacian, signed by the outward normal) times
  sqrt(total area), and Gaussian curvature (angle defect over vertex area) times the total area, each put
  through sign(x) log(1 + |x|) because they are heavy-tailed; per face the mean of its corners, then once
  as it is and once smoothed by 8 steps of area-weighted averaging over edge neighbours. The angle defect
  means nothing at a vertex on a hole's rim (2 pi - its angles is how much surface is missing, pi - its
  angles how the rim turns), so there the logged Gaussian curvature is the harmonic extension of the
  interior vertices' over the vertex graph (0 where no interior vertex is reached): a closed mesh is
  unchanged, and one with holes reads as the surface it was cut from (BENCHMARKS.md, "Holes and the
  Gaussian curvature").
* ``hks`` (Sun, Ovsjanikov & Guibas 2009, heat kernel signature): how much of a unit of heat put at a point
  is still there after time t, at 16 times from small (the point's own neighbourhood: tips, ridges) to
  large (which end of the shape it is on). It is intrinsic, so it tells a finger from a palm or a leg from
  a torso whatever the pose, and it adds that multi-scale view to the AGD's one global number. Computed on
  the mesh scaled to total area 1 from the 64 lowest eigenpairs of the intrinsic Delaunay Laplacian
  (`laplacian`, lumped vertex areas as the mass; not the cotangent one, which caps near 180 degrees
  make indefinite: BENCHMARKS.md), normalised by the heat trace at each time (so on a sphere every point
  is 1) and logged; per face the mean of its corners. Channels ``hks[0..15]`` at times `HKS_TIMES`, the smallest
  about the time the 64th eigenvector decays in.

Ray casting is vectorised over (ray, box) pairs: triangles sorted along a Morton curve under a tree of
bounding boxes (4 children a node); a slab test walks each ray down the boxes it meets, and the
Moller-Trumbore test runs only on the triangles under them. On a 4,000-face work mesh that takes 0.4 s.
"""
from __future__ import annotations

import os
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from .mesh import Mesh

EXTRA_CHANNELS = {
    "sdf": ("sdf_log", "sdf_scaled"),
    "curvature": ("mean_curvature", "gaussian_curvature", "mean_curvature_smooth", "gaussian_curvature_smooth"),
    "hks": tuple(f"hks[{k}]" for k in range(16)),
}
EXTRA_VERSION = 3  # bump when a definition here changes: it keys the cache (2: hks on the intrinsic Laplacian,
# 3: Gaussian curvature on hole rims)
CONE_ANGLE = np.deg2rad(30.0)
N_CONE_RAYS = 4
SMOOTHING_STEPS = 8
HKS_TIMES = np.logspace(-2.0, -0.2, 16)  # on the mesh scaled to total area 1
HKS_EIGENPAIRS = 64
LAPLACIANS = ("cotangent", "intrinsic")
_BRANCH = 4
_RAY_CHUNK = 2048  # rays per vectorised pass on a 4,000-face mesh; fewer on larger ones
_PAIR_BUDGET = 1 << 23  # rays x triangles per pass at worst (a ray meeting every box), for bounded memory
RAY_THREADS = min(4, os.cpu_count() or 1)  # passes run at once (the same distances with any number)


def check_groups(groups) -> tuple[str, ...]:
    """The groups as a tuple in `EXTRA_CHANNELS` order; ValueError naming an unknown one."""
    groups = tuple(groups)
    unknown = [g for g in groups if g not in EXTRA_CHANNELS]
    if unknown:
        raise ValueError(f"unknown extra feature group {unknown[0]!r} (known: {', '.join(EXTRA_CHANNELS)})")
    return tuple(g for g in EXTRA_CHANNELS if g in groups)


def channel_names(groups) -> tuple[str, ...]:
    return tuple(name for g in check_groups(groups) for name in EXTRA_CHANNELS[g])


def compute_extra(mesh: Mesh, groups) -> np.ndarray:
    """``extra  # (F, C_extra) float32`` in `channel_names(groups)` order."""
    columns = []
    compute = {"sdf": shape_diameter_channels, "curvature": curvature_channels, "hks": heat_kernel_signature}
    for group in check_groups(groups):
        columns.append(compute[group](mesh))
    if not columns:
        return np.zeros((mesh.n_faces, 0), np.float32)
    out = np.concatenate(columns, axis=1).astype(np.float32)
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


# -- orientation ----------------------------------------------------------------------------------
def outward_face_normals(mesh: Mesh) -> np.ndarray:
    """(F, 3) unit normals, flipped in every component whose signed volume is negative."""
    tri = mesh.triangles
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0  # (F,)
    comp = mesh.face_components
    volume = np.bincount(comp, signed, minlength=mesh.n_components)
    sign = np.where(volume[comp] < 0, -1.0, 1.0)
    return mesh.face_normals * sign[:, None]


# -- shape diameter -------------------------------------------------------------------------------
def _morton_order(points: np.ndarray) -> np.ndarray:
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-300) * 1023).astype(np.uint64)
    code = np.zeros(len(points), np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(code, kind="stable")


def _box_levels(triangles: np.ndarray, order: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Bounding boxes of a tree over the Morton-sorted triangles, leaves first: level 0 has one box per
    `_BRANCH` consecutive triangles, each next level one per `_BRANCH` boxes below, up to at most `_BRANCH`
    boxes. Node n of level L covers sorted triangles [n B^(L+1), (n+1) B^(L+1))."""
    corners = triangles[order]  # (T, 3, 3)
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    levels = []
    while True:
        n = -(-len(lo) // _BRANCH)
        pad = n * _BRANCH - len(lo)
        lo = np.concatenate([lo, np.repeat(lo[-1:], pad, axis=0)]).reshape(n, _BRANCH, 3).min(axis=1)
        hi = np.concatenate([hi, np.repeat(hi[-1:], pad, axis=0)]).reshape(n, _BRANCH, 3).max(axis=1)
        levels.append((lo, hi))
        if n <= _BRANCH:
            return levels


def ray_cast(origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Distance along each ray to the first triangle it hits (t > 0), inf where none.

    origins (R, 3), directions (R, 3) unit, triangles (T, 3, 3) -> (R,) float64. Vectorised over
    (ray, node) pairs: from the top of `_box_levels` down, each level keeps the pairs whose box the ray
    meets and expands them to the node's children; the leaves' triangles get the Moller-Trumbore test."""
    n_rays, n_tri = len(origins), len(triangles)
    out = np.full(n_rays, np.inf)
    if n_rays == 0 or n_tri == 0:
        return out
    order = _morton_order(triangles.mean(axis=1))
    levels = _box_levels(triangles, order)
    v0 = triangles[:, 0]
    e1 = triangles[:, 1] - v0
    e2 = triangles[:, 2] - v0
    inv = 1.0 / np.where(np.abs(directions) < 1e-12, 1e-12, directions)
    eps = 1e-9 * float(np.linalg.norm(levels[-1][1].max(axis=0) - levels[-1][0].min(axis=0)))
    chunk = max(16, min(_RAY_CHUNK, _PAIR_BUDGET // n_tri))

    def cast(start: int) -> None:  # the rays [start, start + chunk), into their slots of out
        stop = min(start + chunk, n_rays)
        n_top = len(levels[-1][0])
        ray = np.repeat(np.arange(start, stop), n_top)
        node = np.tile(np.arange(n_top), stop - start)
        for lo, hi in reversed(levels):
            inside = node < len(lo)  # children of a padded parent
            ray, node = ray[inside], node[inside]
            # the slab test one axis at a time: reductions over a length-3 axis are slow in numpy
            t_near, t_far = np.zeros(ray.size), np.full(ray.size, np.inf)
            for axis in range(3):
                o, iv = origins[ray, axis], inv[ray, axis]
                t1 = (lo[node, axis] - o) * iv
                t2 = (hi[node, axis] - o) * iv
                np.maximum(t_near, np.minimum(t1, t2), out=t_near)
                np.minimum(t_far, np.maximum(t1, t2), out=t_far)
            keep = t_far >= t_near
            ray = np.repeat(ray[keep], _BRANCH)
            node = (node[keep, None] * _BRANCH + np.arange(_BRANCH)).reshape(-1)
        real = node < n_tri  # the last leaf is padded
        ray, tri = ray[real], order[node[real]]
        if ray.size == 0:
            return
        dx, dy, dz = directions[ray].T
        ax, ay, az = e1[tri].T
        bx, by, bz = e2[tri].T
        # Moller-Trumbore with the cross products written out (np.cross is several times slower)
        px, py, pz = dy * bz - dz * by, dz * bx - dx * bz, dx * by - dy * bx
        det = ax * px + ay * py + az * pz
        sx, sy, sz = (origins[ray] - v0[tri]).T
        qx, qy, qz = sy * az - sz * ay, sz * ax - sx * az, sx * ay - sy * ax
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_det = 1.0 / det
            u = (sx * px + sy * py + sz * pz) * inv_det
            v = (dx * qx + dy * qy + dz * qz) * inv_det
            t = (bx * qx + by * qy + bz * qz) * inv_det
            hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > eps) & np.isfinite(t)
        ray, t = ray[hit], t[hit]
        if ray.size:
            # pairs stay grouped by ray (repeat and masks keep the order): one reduceat per run
            runs = np.flatnonzero(np.r_[True, ray[1:] != ray[:-1]])
            out[ray[runs]] = np.minimum.reduceat(t, runs)

    starts = range(0, n_rays, chunk)
    if RAY_THREADS > 1 and len(starts) > 1:
        # numpy lets go of the GIL in the work of a chunk, so chunks on other cores run at the same time
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(RAY_THREADS, len(starts))) as pool:
            list(pool.map(cast, starts))
    else:
        for start in starts:
            cast(start)
    return out


def shape_diameter(mesh: Mesh) -> np.ndarray:
    """(F,) float64 median first-hit distance of the inward rays of each face (nan where all miss)."""
    normals = outward_face_normals(mesh)
    inward = -normals
    # the triangle's own frame: first edge, then the normal cross it
    edge = mesh.triangles[:, 1] - mesh.triangles[:, 0]
    tangent = edge - np.einsum("ij,ij->i", edge, inward)[:, None] * inward
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-300)
    bitangent = np.cross(inward, tangent)
    directions = [inward]
    for k in range(N_CONE_RAYS):
        phi = 2 * np.pi * k / N_CONE_RAYS
        side = np.cos(phi) * tangent + np.sin(phi) * bitangent
        directions.append(np.cos(CONE_ANGLE) * inward + np.sin(CONE_ANGLE) * side)
    dirs = np.concatenate(directions)  # (F (1 + N), 3), ray r of face f at r * F + f
    # start a hair inside so the face itself is not hit
    scale = np.sqrt(max(mesh.total_area, 1e-300))
    origins = np.tile(mesh.face_centroids + 1e-6 * scale * inward, (1 + N_CONE_RAYS, 1))
    lengths = ray_cast(origins, dirs, mesh.triangles).reshape(1 + N_CONE_RAYS, mesh.n_faces)
    lengths[~np.isfinite(lengths)] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan columns: faces whose rays all miss
        return np.nanmedian(lengths, axis=0)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, 0.5 * cum[-1])])


def shape_diameter_channels(mesh: Mesh) -> np.ndarray:
    """(F, 2): ``sdf_log``, ``sdf_scaled`` (see the module docstring)."""
    sdf = shape_diameter(mesh)
    ok = np.isfinite(sdf) & (sdf > 0)
    if not ok.any():
        return np.zeros((mesh.n_faces, 2))
    median = _weighted_median(sdf[ok], mesh.face_areas[ok] + 1e-300)
    sdf = np.where(ok, sdf, median)
    scale = np.sqrt(max(mesh.total_area, 1e-300))
    return np.stack([np.log2(sdf / median), sdf / scale], axis=1)


# -- curvature ------------------------------------------------------------------------------------
def _signed_log(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log1p(np.abs(x))


def _corner_angles(tri: np.ndarray) -> np.ndarray:
    """(F, 3) interior angle at each corner."""
    angles = np.empty(tri.shape[:2])
    for k in range(3):
        a = tri[:, (k + 1) % 3] - tri[:, k]
        b = tri[:, (k + 2) % 3] - tri[:, k]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        angles[:, k] = np.arccos(np.clip(cos, -1.0, 1.0))
    return angles


def _cotan_weights(mesh: Mesh, angles: np.ndarray) -> scipy.sparse.csr_matrix:
    """(V, V) symmetric cotangent weights: edge (i, j) gets cot of each angle opposite it, over 2."""
    faces, n_v = mesh.faces, mesh.n_vertices
    with np.errstate(divide="ignore"):
        cot = 1.0 / np.tan(np.clip(angles, 1e-6, np.pi - 1e-6))
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j = faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot[:, k]] * 2
    return scipy.sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                   shape=(n_v, n_v)).tocsr()


def laplacian(mesh: Mesh, kind: str = "cotangent") -> tuple[scipy.sparse.csr_matrix, np.ndarray]:
    """``stiffness  # (V, V)`` symmetric with rows summing to 0, and ``mass  # (V,)`` lumped vertex areas,
    of one of `LAPLACIANS`:

    * ``cotangent``: the cotangent weights of the mesh's own triangles (angles clamped at 1e-6 rad) and a
      third of each triangle's area per corner; positive semi-definite except where a triangle has an
      angle within about 1e-6 of 180 degrees (a cap: the clamp bounds its two tiny angles' cot, not the
      near-180 one's);
    * ``intrinsic``: `robust_laplacian.mesh_laplacian` (Sharp & Crane 2020): the cotangent Laplacian of the
      intrinsic Delaunay triangulation of the tufted cover, after mollifying edge lengths by 1e-5 of the
      mean, so slivers, caps, zero-area faces and non-manifold edges get bounded, non-negative weights.
      A vertex in no triangle gets a zero row and mass 0."""
    if kind == "cotangent":
        weights = _cotan_weights(mesh, _corner_angles(mesh.triangles))
        stiffness = scipy.sparse.diags(np.asarray(weights.sum(axis=1)).ravel()) - weights
        return stiffness.tocsr(), mesh.vertex_areas
    if kind == "intrinsic":
        import robust_laplacian  # a compiled extension; only the groups that use it pay its import

        used = np.unique(mesh.faces)
        # compact first: the library's solver wants every vertex in a triangle
        remap = np.zeros(mesh.n_vertices, np.int64)
        remap[used] = np.arange(len(used))
        stiffness, mass = robust_laplacian.mesh_laplacian(np.ascontiguousarray(mesh.vertices[used]),
                                                          np.ascontiguousarray(remap[mesh.faces]))
        stiffness = stiffness.tocoo()
        full = scipy.sparse.coo_matrix((stiffness.data, (used[stiffness.row], used[stiffness.col])),
                                       shape=(mesh.n_vertices, mesh.n_vertices)).tocsr()
        mass_full = np.zeros(mesh.n_vertices)
        mass_full[used] = mass.diagonal()
        return full, mass_full
    raise ValueError(f"unknown Laplacian {kind!r} (known: {', '.join(LAPLACIANS)})")


def curvature_channels(mesh: Mesh, kind: str = "cotangent") -> np.ndarray:
    """(F, 4): mean and Gaussian curvature per face, raw and smoothed (see the module docstring); ``kind``
    is the `laplacian` the mean curvature comes from."""
    n_v, faces = mesh.n_vertices, mesh.faces
    angles = _corner_angles(mesh.triangles)
    if kind == "cotangent":
        # the bundled model's channels, summed in this order so that they stay the same to the bit
        area_v = np.maximum(mesh.vertex_areas, 1e-300)
        weights = _cotan_weights(mesh, angles)
        laplace = weights @ mesh.vertices - np.asarray(weights.sum(axis=1)) * mesh.vertices  # (V, 3)
    else:
        stiffness, mass = laplacian(mesh, kind)
        area_v = np.maximum(mass, 1e-300)
        laplace = -(stiffness @ mesh.vertices)  # (V, 3)
    normals = outward_face_normals(mesh)
    vertex_normal = np.zeros((n_v, 3))
    np.add.at(vertex_normal, faces.reshape(-1), np.repeat(normals * mesh.face_areas[:, None], 3, axis=0))
    # the Laplacian of position is -2 H n (outward n), so convex bumps get positive H
    # |vertex_normal| is about 3 vertex areas on a smooth surface; where the normals cancel (a needle
    # tip) the sign is meaningless, so the value fades to 0 instead of blowing up
    mean_v = -0.5 * np.einsum("ij,ij->i", laplace, vertex_normal) / area_v
    mean_v /= np.maximum(np.linalg.norm(vertex_normal, axis=1), area_v)
    defect = 2 * np.pi - np.bincount(faces.reshape(-1), angles.reshape(-1), minlength=n_v)
    gauss_v = defect / area_v
    total = max(mesh.total_area, 1e-300)
    gauss_log = _fill_rims(mesh, _signed_log(gauss_v * total))
    per_face = np.stack([_signed_log(mean_v * np.sqrt(total))[faces].mean(axis=1),
                         gauss_log[faces].mean(axis=1)], axis=1)  # (F, 2)
    # area-weighted averaging over each face and its edge neighbours
    adjacency = mesh.face_adjacency_matrix + scipy.sparse.identity(mesh.n_faces, format="csr")
    area = mesh.face_areas + 1e-300
    norm = adjacency @ area
    smooth = per_face
    for _ in range(SMOOTHING_STEPS):
        smooth = (adjacency @ (smooth * area[:, None])) / norm[:, None]
    return np.concatenate([per_face, smooth], axis=1)


def _fill_rims(mesh: Mesh, per_vertex: np.ndarray) -> np.ndarray:
    """(V,) ``per_vertex`` with its values on `Mesh.border_vertices` replaced by the harmonic extension of
    the others' over the unweighted vertex graph."""
    rim = mesh.border_vertices
    if not rim.any():
        return per_vertex
    adjacency = (mesh.vertex_graph > 0).astype(np.float64)
    graph_laplacian = scipy.sparse.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency
    on_rim, inside = np.flatnonzero(rim), np.flatnonzero(~rim)
    # the tiny diagonal term makes rim vertices that reach no interior one (a lone strip) solve to 0, not fail
    system = graph_laplacian[on_rim][:, on_rim] + scipy.sparse.identity(len(on_rim)) * 1e-9
    from_inside = -(graph_laplacian[on_rim][:, inside] @ per_vertex[inside])
    filled = per_vertex.copy()
    filled[on_rim] = scipy.sparse.linalg.spsolve(system.tocsc(), from_inside)
    return filled


def laplace_eigenpairs(mesh: Mesh, k: int, kind: str = "intrinsic") -> tuple[np.ndarray, np.ndarray]:
    """The k lowest eigenpairs of a `laplacian` (``kind``) on the mesh scaled to total area 1, with its
    lumped vertex areas as the mass: ``eigenvalues  # (k,)`` ascending, ``eigenvectors  # (V, k)``
    orthonormal in that mass, 0 at vertices in no triangle. k is capped at the number of vertices in a
    triangle minus 1."""
    n_v = mesh.n_vertices
    # a vertex in no triangle has a zero row: left in, each would be one more zero eigenvalue and push a
    # real pair out of the k
    used = np.unique(mesh.faces)
    stiffness, mass = laplacian(mesh, kind)  # (V, V) PSD, (V,)
    stiffness, mass = stiffness[used][:, used], mass[used]
    # the weights do not change with scale; the mass does, so area 1 is the vertex areas over their total
    mass = np.maximum(mass / max(mass.sum(), 1e-300), 1e-12 / len(used))
    k = min(k, len(used) - 1)
    if len(used) <= 4 * k:
        # small meshes: dense and exact (ARPACK wants k well below V)
        inv_sqrt = 1.0 / np.sqrt(mass)
        lam, psi = scipy.linalg.eigh(stiffness.toarray() * inv_sqrt[:, None] * inv_sqrt[None, :])
        lam, phi = lam[:k], psi[:, :k] * inv_sqrt[:, None]
    else:
        # shift-invert just below 0: the factorised matrix is positive definite and the lowest pairs come first
        lam, phi = scipy.sparse.linalg.eigsh(stiffness.tocsc(), k=k, M=scipy.sparse.diags(mass).tocsc(),
                                             sigma=-1e-3, which="LM")
        order = np.argsort(lam)
        lam, phi = lam[order], phi[:, order]
    full = np.zeros((n_v, k))
    full[used] = phi
    return lam, full


def heat_kernel_signature(mesh: Mesh) -> np.ndarray:
    """(F, 16): log of the heat-trace-normalised heat kernel signature at `HKS_TIMES`, per face the mean
    of its corners (see the module docstring)."""
    lam, phi = laplace_eigenpairs(mesh, HKS_EIGENPAIRS, "intrinsic")
    decay = np.exp(-np.outer(np.maximum(lam, 0.0), HKS_TIMES))  # (k, T)
    hks = (phi ** 2) @ decay / decay.sum(axis=0)  # (V, T); 1 everywhere on a sphere
    return np.log(np.maximum(hks, 1e-12))[mesh.faces].mean(axis=1)
