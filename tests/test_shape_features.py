"""Tests for sfcn_core.shape_features (shape diameter, curvature, heat kernel signature) and the extra groups in
the feature settings: known values on analytic shapes, the ray caster against brute force, invariance,
orientation, and the cached `mesh_features` path with extra channels."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sfcn_core import shape_features
from sfcn_core.features import CHANNEL_NAMES, N_CHANNELS, FeatureSettings, channel_names, mesh_features
from sfcn_core.mesh import from_arrays
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path
from sfcn_core.shape_features import (
    EXTRA_CHANNELS,
    compute_extra,
    curvature_channels,
    heat_kernel_signature,
    laplace_eigenpairs,
    laplacian,
    ray_cast,
    shape_diameter,
)

SAMPLES = resource_path("samples")


@pytest.fixture(scope="module")
def octopus():
    return load_mesh(SAMPLES / "octopus_125.off")  # 2,682 faces


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(3, radius=2.0)
    return from_arrays(s.vertices, s.faces)


def _brute_force(origins, directions, triangles):
    """The first hit of every ray against every triangle, one ray at a time (the reference)."""
    out = np.full(len(origins), np.inf)
    v0, e1, e2 = triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    for r, (o, d) in enumerate(zip(origins, directions)):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = o - v0
            u = np.einsum("ij,ij->i", s, p) / det
            q = np.cross(s, e1)
            v = q @ d / det
            t = np.einsum("ij,ij->i", e2, q) / det
        ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & np.isfinite(t)
        if ok.any():
            out[r] = t[ok].min()
    return out


def test_ray_cast_matches_brute_force_on_a_real_mesh(octopus):
    rng = np.random.default_rng(1)
    lo, hi = octopus.vertices.min(axis=0), octopus.vertices.max(axis=0)
    origins = rng.uniform(lo, hi, size=(300, 3))
    # aimed near random face centroids, so most rays hit and some graze past
    aim = octopus.face_centroids[rng.integers(0, octopus.n_faces, 300)] + rng.normal(0, 0.01, (300, 3))
    directions = aim - origins
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    got = ray_cast(origins, directions, octopus.triangles)
    want = _brute_force(origins, directions, octopus.triangles)
    assert 150 < np.isfinite(want).sum() < 300  # the test means something: most rays hit, not all
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-9, atol=1e-12)


def test_ray_cast_in_threads_gives_the_distances_of_one_thread(octopus, monkeypatch):
    """Chunks of rays cast at once on several threads write their own slots: every distance is the one the
    single-threaded cast finds, to the bit, with several chunks (the chunk shrinks with the mesh size)."""
    from sfcn_core import shape_features

    rng = np.random.default_rng(2)
    origins = octopus.face_centroids - 1e-6 * octopus.face_normals
    origins = np.tile(origins, (3, 1))
    directions = -np.tile(octopus.face_normals, (3, 1)) + rng.normal(0, 0.3, origins.shape)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    monkeypatch.setattr(shape_features, "_RAY_CHUNK", 512)
    assert origins.shape[0] > 8 * 512  # many chunks for the threads to share
    monkeypatch.setattr(shape_features, "RAY_THREADS", 1)
    alone = ray_cast(origins, directions, octopus.triangles)
    monkeypatch.setattr(shape_features, "RAY_THREADS", 3)
    threaded = ray_cast(origins, directions, octopus.triangles)
    assert np.isfinite(alone).mean() > 0.9
    np.testing.assert_array_equal(threaded, alone)


def test_sphere_diameter_is_the_chord_of_the_cone(sphere):
    # the inward normal crosses the whole sphere (4); the 30-degree rays make chords of 4 cos 30 = 3.46;
    # the median of 1 + 4 rays is a cone ray
    d = shape_diameter(sphere)
    assert np.all(np.isfinite(d))
    np.testing.assert_allclose(d, 4 * np.cos(np.deg2rad(30)), rtol=0.02)


def test_inward_facing_mesh_gives_the_same_diameter(sphere):
    # reversing the corners turns each triangle's frame (its first edge), so the cone rays' azimuths move
    # and the chords differ a little; a normal left pointing inward would send the rays outward: no hits
    flipped = from_arrays(sphere.vertices, sphere.faces[:, ::-1])
    d = shape_diameter(flipped)
    assert np.all(np.isfinite(d))
    np.testing.assert_allclose(d, shape_diameter(sphere), rtol=0.01)


@pytest.mark.parametrize("thickness", [1.0, 2.0])
def test_diameter_of_a_bar_is_its_thickness(thickness):
    # the long sides of a 6 x t x t bar: the rays cross it, the cone rays slanted by 30 degrees
    box = trimesh.creation.box(extents=(6.0, thickness, thickness)).subdivide().subdivide()
    mesh = from_arrays(box.vertices, box.faces)
    sdf = shape_diameter(mesh)
    long_side = (np.abs(mesh.face_normals[:, 0]) < 0.5) & (np.abs(mesh.face_centroids[:, 0]) < 2.0)
    assert np.median(sdf[long_side]) == pytest.approx(thickness / np.cos(np.deg2rad(30)), rel=0.05)


def test_sphere_curvature_is_positive_and_uniform(sphere):
    c = curvature_channels(sphere)
    mean, gauss = c[:, 0], c[:, 1]
    # H = 1/r = 0.5; scaled by sqrt(area) = sqrt(16 pi) r-free: H sqrt(A) = sqrt(4 pi) = 3.545
    np.testing.assert_allclose(mean, np.log1p(np.sqrt(4 * np.pi)), rtol=0.03)
    # K A = 4 pi (Gauss-Bonnet), the same for every sphere
    np.testing.assert_allclose(gauss, np.log1p(4 * np.pi), rtol=0.03)
    assert c[:, 2:].std(axis=0).max() < c[:, :2].std(axis=0).max() + 1e-12  # smoothing only evens out


def test_gaussian_curvature_on_hole_rims_reads_as_the_surface_they_were_cut_from(sphere):
    # every 20th triangle taken out: about a quarter of the vertices lie on a rim, where 2 pi minus the
    # angles counts the missing triangle as curvature (and pi minus them counts how the rim turns)
    keep = np.arange(sphere.n_faces) % 20 != 0
    holed = from_arrays(sphere.vertices, sphere.faces[keep])
    rim = holed.border_vertices
    assert 0.15 < rim.mean() < 0.5
    gauss = curvature_channels(holed)[:, 1]
    # K = 1/r^2 everywhere on the sphere, times what is left of its area
    np.testing.assert_allclose(gauss, np.log1p(holed.total_area / 4.0), rtol=0.03)


def test_gaussian_curvature_of_an_open_flat_sheet_is_zero():
    xs, ys = np.meshgrid(np.arange(6.0), np.arange(5.0), indexing="ij")
    vertices = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    index = np.arange(xs.size).reshape(xs.shape)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    sheet = from_arrays(vertices, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))
    assert sheet.border_vertices.sum() == 2 * (6 + 5) - 4
    np.testing.assert_allclose(curvature_channels(sheet)[:, [1, 3]], 0.0, atol=1e-9)
    # a strip with no interior vertex at all: 0, not a failed solve
    strip = from_arrays(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0.3], [1, 1, 0.3]]), np.array([[0, 1, 2], [1, 3, 2]]))
    np.testing.assert_allclose(curvature_channels(strip)[:, 1], 0.0, atol=1e-9)


def test_extra_channels_are_invariant_to_rotation_translation_and_scale(octopus):
    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))
    moved = from_arrays(octopus.vertices @ q.T * 3.7 + np.array([1.0, -2.0, 0.5]), octopus.faces)
    a = compute_extra(octopus, ("sdf", "curvature", "hks"))
    b = compute_extra(moved, ("sdf", "curvature", "hks"))
    assert a.shape == (octopus.n_faces, 22) and a.dtype == np.float32
    assert a.std(axis=0).min() > 1e-3  # not constant
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_laplace_eigenvalues_of_a_sphere_are_the_spherical_harmonics(sphere):
    lam, phi = laplace_eigenpairs(sphere, 16)
    # on the unit-area sphere (r^2 = 1/(4 pi)) the eigenvalues are l (l + 1) 4 pi, with multiplicity 2l + 1
    assert abs(lam[0]) < 1e-8
    np.testing.assert_allclose(lam[1:4], 2 * 4 * np.pi, rtol=0.01)
    np.testing.assert_allclose(lam[4:9], 6 * 4 * np.pi, rtol=0.02)
    np.testing.assert_allclose(lam[9:16], 12 * 4 * np.pi, rtol=0.03)
    mass = np.bincount(sphere.faces.reshape(-1), np.repeat(sphere.face_areas / 3, 3)) / sphere.total_area
    np.testing.assert_allclose(phi.T @ (phi * mass[:, None]), np.eye(16), atol=1e-8)


def test_laplace_eigenpairs_sparse_solver_matches_the_dense_one(octopus):
    # 64 pairs of 1,343 vertices go to the shift-invert solver, 400 to the dense one
    sparse_lam, sparse_phi = laplace_eigenpairs(octopus, 64)
    dense_lam, dense_phi = laplace_eigenpairs(octopus, 400)
    np.testing.assert_allclose(sparse_lam[1:], dense_lam[1:64], rtol=1e-6)
    # the eigenvectors agree up to sign where the eigenvalue is simple
    simple = (np.r_[True, np.diff(dense_lam[:64]) > 1e-3 * dense_lam[1:64]]
              & np.r_[np.diff(dense_lam[:65]) > 1e-3 * dense_lam[1:65]])
    overlap = np.abs(np.einsum("vk,vk->k", sparse_phi, dense_phi[:, :64]) /
                     (np.linalg.norm(sparse_phi, axis=0) * np.linalg.norm(dense_phi[:, :64], axis=0)))
    assert simple.sum() > 40
    np.testing.assert_allclose(overlap[simple], 1.0, atol=1e-4)


def _with_caps(mesh, fraction=0.3, eps=1e-6, seed=0):
    """The same surface with a fraction of its faces split in three by a vertex eps off the midpoint of
    an edge: caps whose largest angle is within ~1e-6 of 180 degrees. Also (F',) the face each came from."""
    v, f = mesh.vertices, mesh.faces
    pick = np.flatnonzero(np.random.default_rng(seed).random(len(f)) < fraction)
    g = f[pick]
    mid = 0.5 * (v[g[:, 0]] + v[g[:, 1]])
    p = len(v) + np.arange(len(pick))
    keep = np.ones(len(f), bool)
    keep[pick] = False
    faces = np.vstack([f[keep], np.stack([g[:, 0], g[:, 1], p], 1), np.stack([g[:, 1], g[:, 2], p], 1),
                       np.stack([g[:, 2], g[:, 0], p], 1)])
    capped = from_arrays(np.vstack([v, mid + eps * (v[g[:, 2]] - mid)]), faces)
    return capped, np.r_[np.flatnonzero(keep), pick, pick, pick]


def test_intrinsic_laplacian_keeps_the_spectrum_of_a_mesh_full_of_caps(octopus):
    # 800 caps on the octopus: the cotangent weights clamp the caps' two tiny angles at 1e-6 but not the
    # near-180 one, so the matrix stops being positive semi-definite; the intrinsic Delaunay Laplacian
    # flips the caps away. 2.4% is what splitting the same faces at their centroids costs too (the new
    # vertices take lumped mass): not the caps
    capped, parent = _with_caps(octopus)
    lam0, _ = laplace_eigenpairs(octopus, 64)
    lam, _ = laplace_eigenpairs(capped, 64)
    change = np.abs(lam[1:] - lam0[1:]) / lam0[1:]
    assert lam.min() > -1e-9
    assert np.median(change) < 0.04 and change.max() < 0.1
    bad, _ = laplace_eigenpairs(capped, 64, "cotangent")
    assert bad.min() < -100  # what the cotangent Laplacian gives on the same mesh
    hks0, hks = heat_kernel_signature(octopus), heat_kernel_signature(capped)
    assert np.isfinite(hks).all()
    weight = np.bincount(parent, capped.face_areas, minlength=octopus.n_faces)
    per_parent = np.stack([np.bincount(parent, capped.face_areas * hks[:, t], minlength=octopus.n_faces)
                           for t in range(hks.shape[1])], axis=1) / weight[:, None]
    # the HKS spreads over 0.85 log units across the faces; the caps move it by 1/300 of that
    assert np.abs(per_parent - hks0).mean() < 0.005


def test_vertices_in_no_triangle_add_no_eigenpairs(octopus):
    # a hole leaves its inner vertices unreferenced: each used to be one more zero eigenvalue
    holed = from_arrays(octopus.vertices, octopus.faces[200:])
    used = np.unique(holed.faces)
    assert len(used) < holed.n_vertices and holed.n_components == 1
    compact = from_arrays(holed.vertices[used], np.searchsorted(used, holed.faces))
    for kind in shape_features.LAPLACIANS:
        lam, phi = laplace_eigenpairs(holed, 64, kind)
        lam_c, _ = laplace_eigenpairs(compact, 64, kind)
        assert lam[1] > 1.0  # one zero eigenvalue, one component
        np.testing.assert_allclose(lam, lam_c, rtol=1e-8, atol=1e-10)
        np.testing.assert_array_equal(np.delete(phi, used, axis=0), 0.0)


def test_unknown_laplacian_is_refused(octopus):
    with pytest.raises(ValueError, match="unknown Laplacian 'uniform'"):
        laplacian(octopus, "uniform")


def test_heat_kernel_signature_is_one_on_a_sphere_and_tracks_the_extremities(sphere, octopus):
    # every point of a sphere is alike: the heat-trace-normalised HKS is 1, its log 0, at every time
    assert np.abs(heat_kernel_signature(sphere)).max() < 0.02
    hks = heat_kernel_signature(octopus)
    assert hks.shape == (octopus.n_faces, 16)
    # heat stays longest at the ends of the tentacles, where the average geodesic distance is largest too
    agd = mesh_features(octopus, use_cache=False)[:, 0]
    assert np.corrcoef(hks[:, -1], agd)[0, 1] > 0.9
    assert hks[:, -1].std() > 0.1  # the sphere's spread is below 0.003


def test_unknown_group_is_refused():
    with pytest.raises(ValueError, match="unknown extra feature group 'colour'"):
        FeatureSettings(extra=("colour",))


def test_settings_round_trip_and_channel_names():
    settings = FeatureSettings(extra=("curvature", "sdf"))  # put in the canonical order
    assert settings.extra == ("sdf", "curvature")
    assert FeatureSettings.from_dict(settings.to_dict()) == settings
    names = channel_names(settings)
    assert names[:N_CHANNELS] == CHANNEL_NAMES
    assert names[N_CHANNELS:] == EXTRA_CHANNELS["sdf"] + EXTRA_CHANNELS["curvature"]
    # models written before the extra groups existed have no "extra" key
    assert FeatureSettings.from_dict({"n_targets": 256, "seed": 0}).extra == ()


def test_mesh_features_appends_the_extra_channels_and_caches_them(octopus, tmp_path, monkeypatch):
    monkeypatch.setenv("SFCN_CACHE_DIR", str(tmp_path))
    base = mesh_features(octopus)
    settings = FeatureSettings(extra=("sdf", "curvature"))
    full = mesh_features(octopus, settings)
    assert full.shape == (octopus.n_faces, N_CHANNELS + 6)
    np.testing.assert_array_equal(full[:, :N_CHANNELS], base)
    np.testing.assert_allclose(full[:, N_CHANNELS:], compute_extra(octopus, settings.extra), rtol=1e-6)
    assert len(list((tmp_path / "extra_features").glob("*.npz"))) == 1
    calls = []
    monkeypatch.setattr(shape_features, "compute_extra", lambda *a: calls.append(a))
    again = mesh_features(octopus, settings)  # from the cache: compute_extra is not called
    assert calls == []
    np.testing.assert_array_equal(again, full)


def test_cli_features_with_extra_groups_writes_their_channels(tmp_path, octopus, monkeypatch):
    from sfcn_core.cli import EXTRA_GROUPS, main

    monkeypatch.setenv("SFCN_CACHE_DIR", str(tmp_path / "cache"))
    assert set(EXTRA_GROUPS) == set(EXTRA_CHANNELS)  # the command line offers every group there is
    out = tmp_path / "octopus.npz"
    assert main(["features", str(SAMPLES / "octopus_125.off"), "-o", str(out), "--extra", "curvature"]) == 0
    with np.load(out, allow_pickle=False) as data:
        feats, names = data["features"], list(data["channels"])
    assert names == list(CHANNEL_NAMES) + list(EXTRA_CHANNELS["curvature"])
    assert feats.shape == (octopus.n_faces, N_CHANNELS + 4)
    np.testing.assert_allclose(feats[:, N_CHANNELS:], compute_extra(octopus, ("curvature",)), rtol=1e-6)
