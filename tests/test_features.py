"""Tests for sfcn_core.features: exact mode against brute-force references, invariance, subdivision,
components and open meshes, the field API, the cache and the `sfcn features` command."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.csgraph
import trimesh

from sfcn_core import cache, features
from sfcn_core.features import (
    CHANNEL_NAMES,
    N_CHANNELS,
    FeatureSettings,
    compute_features,
    face_field,
    face_histograms,
    mesh_features,
)
from sfcn_core.mesh import from_arrays
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")
EXACT = FeatureSettings(n_targets=None)


@pytest.fixture(scope="module")
def octopus():
    return load_mesh(SAMPLES / "octopus_125.off")  # 2,682 faces, 1,343 vertices


@pytest.fixture(scope="module")
def small_mesh(octopus):
    """A real mesh decimated to about 600 faces, for brute force."""
    import fast_simplification

    v, f = fast_simplification.simplify(octopus.vertices, octopus.faces, target_reduction=0.78)
    return from_arrays(v, f)


@pytest.fixture(scope="module")
def octopus_exact(octopus):
    return compute_features(octopus, EXACT)


# -- brute force references ---------------------------------------------------------------------
def _reference(mesh, face_ids):
    """Plain per-face loops over every vertex, straight from the definitions in the module docstring:
    the all-pairs Dijkstra matrix, area weights from trimesh, arccos and log for the bins."""
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    area = np.zeros(mesh.n_vertices)
    for f, a in zip(mesh.faces, tm.area_faces):
        for v in f:
            area[v] += a / 3.0
    dist = scipy.sparse.csgraph.dijkstra(mesh.vertex_graph, directed=False)  # (V, V)
    targets = [v for v in range(mesh.n_vertices) if area[v] > 0]
    vertex_agd = np.array([sum(area[t] * dist[v, t] for t in targets) / sum(area[t] for t in targets)
                           for v in range(mesh.n_vertices)])
    face_agd = vertex_agd[mesh.faces].mean(axis=1)
    agd = (face_agd - face_agd.min()) / (face_agd.max() - face_agd.min())
    mean_geodesic = float((vertex_agd * area).sum() / area.sum())
    centre = (tm.triangles_center * tm.area_faces[:, None]).sum(axis=0) / tm.area_faces.sum()
    radius = max(np.linalg.norm(mesh.vertices[t] - centre) for t in targets)
    rows = []
    for f in face_ids:
        p = tm.triangles_center[f]
        n = tm.face_normals[f]
        sc = np.zeros((5, 6))
        spin = np.zeros((8, 8))
        for t in targets:
            d = float(np.mean([dist[v, t] for v in mesh.faces[f]]))
            r = d / mean_geodesic
            lr = math.log(r) if r > 0 else -math.inf
            rb = min(max(int(math.floor((lr - math.log(1 / 8)) / ((math.log(2) - math.log(1 / 8)) / 5))), 0), 4)
            x = mesh.vertices[t] - p
            norm = float(np.linalg.norm(x))
            beta = float(np.dot(n, x))
            if abs(beta) <= 1e-9 * radius:
                beta = 0.0  # in the face's plane: angle pi/2, the first angle of bin 3
            if beta == 0.0 or norm == 0.0:
                ab = 3
            else:
                ab = min(int(math.acos(max(-1.0, min(1.0, beta / norm))) / (math.pi / 6)), 5)
            sc[rb, ab] += area[t]
            alpha = math.sqrt(max(norm * norm - beta * beta, 0.0))
            width, bin_size = 4 * radius, 4 * radius / 8  # beta spans [-2R, 2R], alpha [0, 2R]
            i = min(max(int(math.floor((width / 2 - beta) / bin_size)), 0), 7)
            j = min(int(math.floor(alpha / (2 * radius / 8))), 7)
            spin[i, j] += area[t]
        total = sum(area[t] for t in targets)
        rows.append(np.concatenate([[agd[f]], (sc / total).ravel(), (spin / total).ravel()]))
    return np.array(rows)


def test_channel_layout():
    assert N_CHANNELS == 95 and len(CHANNEL_NAMES) == 95
    assert CHANNEL_NAMES[0] == "agd" and CHANNEL_NAMES[1] == "shape_context[0]"
    assert CHANNEL_NAMES[30] == "shape_context[29]" and CHANNEL_NAMES[31] == "spin_image[0]"
    assert CHANNEL_NAMES[94] == "spin_image[63]"


def test_exact_mode_matches_brute_force(small_mesh):
    feats = compute_features(small_mesh, EXACT)
    assert feats.shape == (small_mesh.n_faces, 95) and feats.dtype == np.float32
    rng = np.random.default_rng(1)
    face_ids = rng.choice(small_mesh.n_faces, 12, replace=False)
    ref = _reference(small_mesh, face_ids)
    np.testing.assert_allclose(feats[face_ids], ref, atol=1e-6)
    assert np.abs(feats[:, 1:]).max() > 0.05  # the histograms are not trivially flat


def test_all_vertices_as_sampled_targets_equals_exact(small_mesh):
    """Farthest-point sampling of every vertex: each Voronoi cell is its own vertex, so the weights are the
    vertex areas and the result is exact mode's."""
    exact = compute_features(small_mesh, EXACT)
    sampled = compute_features(small_mesh, FeatureSettings(n_targets=small_mesh.n_vertices))
    np.testing.assert_allclose(sampled, exact, atol=1e-6)


def test_histograms_sum_to_one_and_agd_in_unit_range(octopus_exact):
    f = octopus_exact
    np.testing.assert_allclose(f[:, features.SC_SLICE].sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(f[:, features.SPIN_SLICE].sum(axis=1), 1.0, atol=1e-5)
    assert f[:, 0].min() == 0.0 and f[:, 0].max() == pytest.approx(1.0)
    assert np.all(f >= 0)


def _random_similarity(mesh, seed):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1  # a rotation, not a reflection
    scale = rng.uniform(0.2, 5.0)
    shift = rng.normal(scale=10.0, size=3)
    return from_arrays(mesh.vertices @ q.T * scale + shift, mesh.faces)


@pytest.mark.parametrize("settings", [EXACT, FeatureSettings(n_targets=128, seed=3)], ids=["exact", "sampled"])
def test_invariant_under_rotation_translation_scale(octopus, octopus_exact, settings):
    base = octopus_exact if settings.n_targets is None else compute_features(octopus, settings)
    moved = compute_features(_random_similarity(octopus, 7), settings)
    # geodesic sampling from a fixed vertex index and bins with no rounding-sensitive edge (in-plane targets
    # snapped to beta = 0): equal up to float32 rounding
    np.testing.assert_allclose(moved, base, atol=1e-6)
    assert np.abs(base[:, 1:]).max() > 0.05


def test_subdivided_copy_gives_close_features(octopus):
    v, f, index = trimesh.remesh.subdivide(octopus.vertices, octopus.faces, return_index=True)
    fine = from_arrays(v, f)
    settings = FeatureSettings(n_targets=256)
    coarse_f = compute_features(octopus, settings)
    fine_f = compute_features(fine, settings)
    children = np.array([index[k] for k in range(octopus.n_faces)])  # (F, 4)
    per_parent = fine_f[children].mean(axis=1)
    hist_diff = np.abs(per_parent[:, 1:] - coarse_f[:, 1:]).mean()
    assert hist_diff < 0.01, hist_diff
    assert np.corrcoef(per_parent[:, 0], coarse_f[:, 0])[0, 1] > 0.99
    # and a different mesh's features are much farther: the comparison can fail
    other = compute_features(load_mesh(SAMPLES / "glasses_52.off"), settings)
    assert np.abs(other[: octopus.n_faces, 1:] - coarse_f[: other.shape[0], 1:]).mean() > 3 * hist_diff


def test_sampled_close_to_exact(octopus, octopus_exact):
    sampled = compute_features(octopus, FeatureSettings(n_targets=256))
    assert np.abs(sampled[:, 1:] - octopus_exact[:, 1:]).mean() < 0.01
    assert np.corrcoef(sampled[:, 0], octopus_exact[:, 0])[0, 1] > 0.99


def test_two_components_use_distances_within_each(small_mesh):
    """Two far-apart copies of a mesh (and an unused vertex): in exact mode each copy's features equal the
    single mesh's, since geodesics stay inside a component and the spin image's frame is each piece's own
    (several shapes in one file); all output is finite."""
    v, f = small_mesh.vertices, small_mesh.faces
    far = v + np.array([1000.0, 0.0, 0.0])
    double = from_arrays(np.vstack([v, far, [[5.0, 5.0, 5.0]]]), np.vstack([f, f + len(v)]))
    single = compute_features(small_mesh, EXACT)
    both = compute_features(double, EXACT)
    assert np.all(np.isfinite(both))
    n = small_mesh.n_faces
    assert double.pieces[0] == 2
    for part in (both[:n], both[n:]):
        np.testing.assert_allclose(part, single, atol=1e-5)
        np.testing.assert_allclose(part[:, features.SPIN_SLICE].sum(axis=1), 1.0, atol=1e-5)
    # sampled mode with fewer targets than components still gives every component a target
    tiny = compute_features(double, FeatureSettings(n_targets=1))
    assert np.all(np.isfinite(tiny))
    np.testing.assert_allclose(tiny[:, features.SC_SLICE].sum(axis=1), 1.0, atol=1e-5)


def test_each_shape_apart_has_its_own_frame_and_small_pieces_their_nearest_shapes():
    human = load_mesh(SAMPLES / "human_9.off")
    v, f = human.vertices, human.faces
    beside = np.array([1.5 * np.ptp(v[:, 0]), 0.0, 0.0])
    # a small piece (under PIECE_SHARE of the area) apart from the shapes, above the second human's head
    small = (v - v.mean(axis=0)) * 0.1 + v.mean(axis=0) + beside + np.array([0.0, 0.75 * np.ptp(v[:, 1]), 0.0])
    assert features.piece_frames(from_arrays(np.r_[v, small], np.r_[f, f + len(v)])) is None  # one shape
    mesh = from_arrays(np.r_[v, v + beside, small], np.r_[f, f + len(v), f + 2 * len(v)])
    assert mesh.pieces[0] == 3
    frame = features.piece_frames(mesh)
    piece = mesh.pieces[1]
    n = len(v)
    assert len(set(frame[:n])) == len(set(frame[n:2 * n])) == 1 and frame[0] != frame[n]
    np.testing.assert_array_equal(frame[2 * n:], frame[n])
    assert frame[0] == piece[0] and frame[n] == piece[n] and piece[2 * n] not in (piece[0], piece[n])


def _halves_apart(mesh, gap):
    """``mesh`` in two halves with their own vertices, the second moved by ``gap`` of the diagonal."""
    half = (mesh.face_centroids[:, 0] > np.median(mesh.face_centroids[:, 0])).astype(int)
    diagonal = np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    vertices = np.r_[mesh.vertices, mesh.vertices + gap * diagonal * np.array([0.6, 0.0, 0.8])]
    return from_arrays(vertices, mesh.faces + half[:, None] * mesh.n_vertices)


def test_parts_that_touch_are_measured_as_one_surface():
    """human_9 in two halves a hair apart (0.1% of the diagonal: each its own part, too far for the
    weld): the contact edges join them, and the features are the whole mesh's to within the sampling's
    noise; measured apart (no contact edges), each half's are its own shape's."""
    mesh = load_mesh(SAMPLES / "human_9.off")
    assert mesh.vertex_contacts[0].shape == (0, 2) and features.geodesic_graph(mesh) is mesh.vertex_graph
    split = _halves_apart(mesh, 1e-3)
    pairs, lengths = split.vertex_contacts
    assert split.n_components > mesh.n_components and pairs.shape[0] > 100
    assert np.all(pairs[:, 0] < mesh.n_vertices) and np.all(pairs[:, 1] >= mesh.n_vertices)
    assert lengths.max() <= split.edge_lengths.max()
    settings = FeatureSettings(n_targets=128)
    whole, joined = compute_features(mesh, settings), compute_features(split, settings)
    split.__dict__["vertex_contacts"] = (np.zeros((0, 2), np.int64), np.zeros(0))  # the same mesh measured apart
    split.__dict__.pop("pieces")  # found from the contacts
    apart = compute_features(split, settings)
    def distance_to_whole(got):  # mean |AGD| difference, mean shape-context L1 distance
        difference = np.abs(got - whole)
        return difference[:, 0].mean(), difference[:, features.SC_SLICE].sum(axis=1).mean()

    agd, shape_context = distance_to_whole(joined)
    assert agd < 0.01 and shape_context < 0.2
    agd, shape_context = distance_to_whole(apart)
    assert agd > 0.2 and shape_context > 0.4


def test_parts_apart_have_no_contact_edges(small_mesh):
    v, f = small_mesh.vertices, small_mesh.faces
    double = from_arrays(np.vstack([v, v + np.array([1000.0, 0.0, 0.0])]), np.vstack([f, f + len(v)]))
    assert double.vertex_contacts[0].shape == (0, 2) and double.face_contacts.shape == (0, 2)
    assert features.geodesic_graph(double) is double.vertex_graph


def test_open_mesh_and_degenerate_faces_are_finite(octopus):
    keep = np.ones(octopus.n_faces, bool)
    keep[::7] = False  # many holes
    faces = octopus.faces[keep]
    faces = np.vstack([faces, [[faces[0, 0], faces[0, 0], faces[0, 1]]]])  # a degenerate triangle
    holed = from_arrays(octopus.vertices, faces)
    assert holed.n_components >= 1
    for settings in (EXACT, FeatureSettings(n_targets=64)):
        f = compute_features(holed, settings)
        assert np.all(np.isfinite(f))
        np.testing.assert_allclose(f[:, features.SC_SLICE].sum(axis=1), 1.0, atol=1e-5)
        np.testing.assert_allclose(f[:, features.SPIN_SLICE].sum(axis=1), 1.0, atol=1e-5)


def test_zero_area_component_is_finite():
    flat = from_arrays([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 5, 0], [1, 5, 0], [0, 6, 0]],
                       [[0, 1, 2], [3, 4, 5]])  # a collinear (zero-area) triangle beside a real one
    f = compute_features(flat, EXACT)
    assert np.all(np.isfinite(f))
    np.testing.assert_allclose(f[:, features.SC_SLICE].sum(axis=1), 1.0, atol=1e-5)


def test_exact_mode_without_room_for_the_matrix_gives_the_same(small_mesh, monkeypatch):
    """Exact mode computes the distances twice in chunks when the (V, V) matrix does not fit."""
    kept = compute_features(small_mesh, EXACT)
    monkeypatch.setattr(features, "_EXACT_KEEP_BYTES", 0)
    monkeypatch.setattr(features, "_SOURCE_CHUNK_BYTES", 4 * small_mesh.n_vertices * 40)  # 40 rows a chunk
    monkeypatch.setattr(features, "_CHUNK_ELEMENTS", 5000)  # and several face chunks per target chunk
    seen = []
    chunked = compute_features(small_mesh, EXACT, progress=seen.append)
    np.testing.assert_array_equal(chunked, kept)
    assert len(seen) > 10 and seen[-1] == 1.0
    assert all(0.0 <= a <= b <= 1.0 for a, b in zip(seen, seen[1:]))


def test_progress_is_monotone_and_can_cancel(small_mesh):
    seen = []
    mesh_features(small_mesh, FeatureSettings(n_targets=64, seed=9), progress=seen.append)
    assert len(seen) >= 4 and seen[-1] == 1.0
    assert all(0.0 <= a <= b <= 1.0 for a, b in zip(seen, seen[1:]))

    class Stop(Exception):
        pass

    def stop(fraction):
        if fraction > 0.3:
            raise Stop

    before = set(_entries())
    with pytest.raises(Stop):
        mesh_features(small_mesh, FeatureSettings(n_targets=64, seed=10), progress=stop)
    assert set(_entries()) == before  # nothing cached


# -- field API ----------------------------------------------------------------------------------
def test_face_field_and_histograms(octopus_exact):
    f = octopus_exact
    np.testing.assert_array_equal(face_field(f, "agd"), f[:, 0])
    np.testing.assert_array_equal(face_field(f, "shape_context[7]"), f[:, 8])
    np.testing.assert_array_equal(face_field(f, "spin_image[63]"), f[:, 94])
    sc, spin = face_histograms(f, 10)
    assert sc.shape == (5, 6) and spin.shape == (8, 8)
    assert sc[1, 1] == f[10, 1 + 7] and spin[7, 7] == f[10, 94]
    assert sc.sum() == pytest.approx(1.0, abs=1e-5) and spin.sum() == pytest.approx(1.0, abs=1e-5)
    for bad in ("AGD", "shape_context[30]", "spin_image[-1]", "curvature"):
        with pytest.raises(ValueError, match="unknown feature field"):
            face_field(f, bad)
    with pytest.raises(ValueError, match="the 95 thesis channels first"):
        face_field(f[:, :94], "agd")
    with pytest.raises(ValueError, match="out of range"):
        face_histograms(f, f.shape[0])


# -- cache --------------------------------------------------------------------------------------
def _entries():
    folder = cache.cache_dir() / "features"
    return sorted(folder.glob("*.npz")) if folder.exists() else []


def test_cache_hit_miss_and_corrupt_entry(small_mesh):
    settings = FeatureSettings(n_targets=32, seed=5)
    before = set(_entries())
    first = mesh_features(small_mesh, settings)
    new = set(_entries()) - before
    assert len(new) == 1
    entry = new.pop()
    with np.load(entry, allow_pickle=False) as data:
        np.testing.assert_array_equal(data["features"], first)
    second = mesh_features(small_mesh, settings)
    np.testing.assert_array_equal(second, first)
    assert second.dtype == np.float32

    # a changed setting misses: a new entry and different values
    other = mesh_features(small_mesh, FeatureSettings(n_targets=32, seed=6))
    assert len(set(_entries()) - before) == 2
    assert not np.array_equal(other, first)

    # a trusted-looking but wrong entry is recomputed, not returned
    cache.save("features", features._cache_key(small_mesh, settings), {"features": np.zeros((3, 95), np.float32)})
    np.testing.assert_array_equal(mesh_features(small_mesh, settings), first)
    # a corrupt file is recomputed and rewritten
    entry.write_bytes(b"not a zip file at all")
    np.testing.assert_array_equal(mesh_features(small_mesh, settings), first)
    with np.load(entry, allow_pickle=False) as data:
        np.testing.assert_array_equal(data["features"], first)


def test_cache_key_depends_on_geometry(small_mesh):
    moved = from_arrays(small_mesh.vertices * 2.0, small_mesh.faces)
    assert features._cache_key(moved, FeatureSettings()) != features._cache_key(small_mesh, FeatureSettings())


def test_settings_validation():
    with pytest.raises(ValueError, match="n_targets"):
        FeatureSettings(n_targets=0)
    s = FeatureSettings(n_targets=100, seed=2)
    assert FeatureSettings.from_dict(s.to_dict()) == s


# -- command line -------------------------------------------------------------------------------
def _write_off_with_quad(path: Path, mesh) -> None:
    """The mesh as OFF plus one quad (a separate square) placed first, so the file has one face fewer than
    the loaded triangles and the file's face order differs from the triangle order."""
    n = mesh.n_vertices
    square = [[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [1.0, 1.0, 5.0], [0.0, 1.0, 5.0]]
    lines = ["OFF", f"{n + 4} {mesh.n_faces + 1} 0"]
    lines += [" ".join(f"{x:.17g}" for x in v) for v in np.vstack([mesh.vertices, square])]
    lines.append(f"4 {n} {n + 1} {n + 2} {n + 3}")
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")


def test_cli_one_mesh_writes_npz_in_file_face_order(tmp_path, small_mesh):
    from sfcn_core.cli import main

    path = tmp_path / "with_quad.off"
    _write_off_with_quad(path, small_mesh)
    mesh = load_mesh(path)
    assert mesh.n_faces == mesh.n_source_faces + 1 == small_mesh.n_faces + 2
    out = tmp_path / "out.npz"
    assert main(["features", str(path), "-o", str(out)]) == 0
    with np.load(out, allow_pickle=False) as data:
        feats, names = data["features"], data["channels"]
    assert feats.shape == (mesh.n_source_faces, 95) and feats.dtype == np.float32
    assert names.dtype.kind == "U" and list(names) == list(CHANNEL_NAMES)
    per_triangle = mesh_features(mesh, FeatureSettings())
    triangle_of_file_face = np.array([np.flatnonzero(mesh.source_face == k)[0] for k in range(mesh.n_source_faces)])
    np.testing.assert_array_equal(feats, per_triangle[triangle_of_file_face])


def test_cli_folder_with_workers_and_exact(tmp_path):
    from sfcn_core.cli import main

    data = tmp_path / "data"
    data.mkdir()
    for name in ("octopus_125.off", "glasses_52.off"):
        (data / name).write_bytes((SAMPLES / name).read_bytes())
    out = tmp_path / "out"
    assert main(["features", str(data), "-o", str(out), "--workers", "2", "--targets", "64"]) == 0
    for name in ("octopus_125", "glasses_52"):
        mesh = load_mesh(data / f"{name}.off")
        with np.load(out / f"{name}.npz", allow_pickle=False) as got:
            np.testing.assert_array_equal(got["features"], compute_features(mesh, FeatureSettings(n_targets=64)))
    single = tmp_path / "exact.npz"
    assert main(["features", str(data / "glasses_52.off"), "-o", str(single), "--exact"]) == 0
    with np.load(single, allow_pickle=False) as got:
        np.testing.assert_array_equal(got["features"], compute_features(load_mesh(data / "glasses_52.off"), EXACT))


def test_cli_bad_input(tmp_path, capsys):
    from sfcn_core.cli import main

    bad = tmp_path / "broken.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    assert main(["features", str(bad)]) == 2
    assert "broken.off" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["features", str(empty)]) == 2
    assert "no mesh files" in capsys.readouterr().err
