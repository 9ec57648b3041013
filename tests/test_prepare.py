"""The shared preparation stage on real meshes: simplification, correspondence, label transfer, fallback."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from sfcn_core import cache, prepare
from sfcn_core.errors import Cancelled
from sfcn_core.features import N_CHANNELS, FeatureSettings
from sfcn_core.labels import find_labels_beside, read_labels
from sfcn_core.mesh import MeshError, from_arrays
from sfcn_core.metrics import area_accuracy
from sfcn_core.prepare import PreparationWarning, PrepSettings, prepare_mesh, work_labels
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")
FAST = FeatureSettings(n_targets=64)


def _labelled(path):
    mesh = load_mesh(path)
    return mesh, read_labels(find_labels_beside(path), mesh).labels


def test_settings_round_trip_and_validation():
    settings = PrepSettings(work_faces=3000, features=FeatureSettings(n_targets=128, seed=3), levels=8, seed=2)
    data = settings.to_dict()
    assert data["work_faces"] == 3000 and data["features"]["n_targets"] == 128 and data["levels"] == 8
    assert PrepSettings.from_dict(data) == settings
    assert PrepSettings.from_dict({"work_faces": None}).work_faces is None
    with pytest.raises(ValueError, match="unknown"):
        PrepSettings.from_dict({**data, "colour": 1})
    with pytest.raises(ValueError, match="work_faces"):
        PrepSettings(work_faces=0)


def test_prepare_simplifies_and_maps_every_triangle():
    mesh = load_mesh(SAMPLES / "chair_114.off")  # 11,588 faces
    stages = []
    prepared = prepare_mesh(mesh, PrepSettings(work_faces=3000, features=FAST),
                            progress=lambda stage, fraction: stages.append((stage, fraction)))
    work = prepared.work_mesh
    assert prepared.simplified and prepared.warning is None
    assert 2700 <= work.n_faces <= 3300
    assert prepared.to_work.shape == (mesh.n_faces,) and prepared.to_work.dtype == np.int64
    assert prepared.to_work.min() >= 0 and prepared.to_work.max() < work.n_faces
    assert prepared.features.shape == (work.n_faces, N_CHANNELS) and prepared.features.dtype == np.float32
    assert prepared.pyramid.n_faces == work.n_faces and prepared.pyramid.h % 4**5 == 0
    placed = prepared.mesh  # the input in the frame the work mesh lives in (repair.normalise_placement)
    np.testing.assert_array_equal(placed.faces, mesh.faces)
    assert abs(work.total_area / placed.total_area - 1) < prepare.AREA_TOLERANCE
    # every input triangle lies near the triangle standing for it: within a few work-triangle sizes
    gap = np.linalg.norm(placed.face_centroids - work.face_centroids[prepared.to_work], axis=1)
    assert gap.max() < 4 * np.sqrt(work.face_areas.max() * 2)
    # almost every work triangle stands for some input triangle
    assert np.unique(prepared.to_work).size > 0.9 * work.n_faces
    names = [s for s, _ in stages]  # the features stage reports from inside the computation too
    assert names == ["features"] * names.count("features") + ["pyramid", "pyramid"] and names.count("features") > 3
    feature_fractions = [f for s, f in stages if s == "features"]
    assert feature_fractions == sorted(feature_fractions) and feature_fractions[-1] == 1.0
    assert stages[-1] == ("pyramid", 1.0)


def test_small_mesh_is_used_as_it_is():
    mesh = load_mesh(SAMPLES / "octopus_125.off")  # 2,682 faces: between half of work_faces and work_faces
    prepared = prepare_mesh(mesh, PrepSettings(work_faces=4000, features=FAST))
    assert not prepared.simplified and prepared.work_mesh is prepared.mesh
    np.testing.assert_array_equal(prepared.work_mesh.faces, mesh.faces)
    np.testing.assert_array_equal(prepared.to_work, np.arange(mesh.n_faces))
    labels = np.arange(mesh.n_faces) % 5
    np.testing.assert_array_equal(work_labels(prepared, labels), labels)


def test_coarse_mesh_is_subdivided_to_the_working_resolution():
    """Under half of work_faces a mesh is split (each triangle into 4, the same surface) until it is at
    least half, then decimated when above: the network reads about work_faces triangles whatever came in."""
    mesh, truth = _labelled(SAMPLES / "octopus_125.off")  # 2,682 faces
    split = prepare.subdivide(mesh)
    assert split.n_faces == 4 * mesh.n_faces and split.n_components == mesh.n_components
    assert split.total_area == pytest.approx(mesh.total_area, rel=1e-12)
    # connected as the input: every edge split in two, and 3 new edges inside each triangle
    assert split.face_adjacency.shape[0] == 2 * mesh.face_adjacency.shape[0] + 3 * mesh.n_faces
    # each triangle's four children: same winding (normals agree), the middle one at the same centroid
    parent = np.tile(np.arange(mesh.n_faces), 4)
    assert np.all(np.einsum("ij,ij->i", split.face_normals, mesh.face_normals[parent]) > 0.999)
    np.testing.assert_allclose(split.face_centroids[3 * mesh.n_faces:], mesh.face_centroids, atol=1e-12)
    for work_faces, expected in ((6000, range(5400, 6601)), (20000, range(10728, 10729))):
        prepared = prepare_mesh(mesh, PrepSettings(work_faces=work_faces, features=FAST))
        assert prepared.simplified and prepared.work_mesh.n_faces in expected, prepared.work_mesh.n_faces
        assert abs(prepared.work_mesh.total_area / prepared.mesh.total_area - 1) < prepare.AREA_TOLERANCE
        assert prepare.transfer_accuracy(prepared, truth) > 0.99


@pytest.mark.parametrize("name", ["airplane_74", "chair_114", "human_9", "plier_214"])
def test_label_round_trip_keeps_most_area(name):
    mesh, truth = _labelled(SAMPLES / f"{name}.off")
    prepared = prepare_mesh(mesh, PrepSettings(work_faces=2000, features=FAST))
    assert prepared.simplified
    on_work = work_labels(prepared, truth)
    assert on_work.shape == (prepared.work_mesh.n_faces,)
    assert set(np.unique(on_work)) <= set(np.unique(truth))
    back = on_work[prepared.to_work]
    accuracy = area_accuracy(mesh, back, truth)
    assert accuracy > 0.97, accuracy
    assert prepare.transfer_accuracy(prepared, truth) == pytest.approx(accuracy)
    # each label keeps most of its own area too (no small part swallowed)
    for label in np.unique(truth):
        area = mesh.face_areas[truth == label].sum()
        kept = mesh.face_areas[(truth == label) & (back == label)].sum()
        assert kept > 0.8 * area, (name, label, kept / area)


def test_work_labels_vote_is_area_weighted_and_keeps_unlabelled():
    mesh, truth = _labelled(SAMPLES / "human_9.off")
    prepared = prepare_mesh(mesh, PrepSettings(work_faces=1500, features=FAST))
    labels = truth.copy()
    labels[mesh.face_components == 0] = -1  # one component: the whole mesh unlabelled
    out = work_labels(prepared, labels)
    # every work triangle was mapped only by unlabelled triangles or is an orphan next to them
    assert np.all(out == -1)
    # an independent loop-free check of the vote on one work triangle with several mapped triangles
    counts = np.bincount(prepared.to_work, minlength=prepared.work_mesh.n_faces)
    w = int(np.argmax(counts))
    members = np.flatnonzero(prepared.to_work == w)
    area_per_label = {int(k): mesh.face_areas[members][truth[members] == k].sum() for k in np.unique(truth[members])}
    assert work_labels(prepared, truth)[w] == max(area_per_label, key=area_per_label.get)
    with pytest.raises(ValueError, match=f"\\({mesh.n_faces},\\)"):
        work_labels(prepared, truth[:-1])


def test_multi_component_mesh():
    a, la = _labelled(SAMPLES / "human_9.off")
    b, lb = _labelled(SAMPLES / "plier_214.off")
    # plier beside the human, scaled to a comparable size
    scale = np.ptp(a.vertices, axis=0).max() / np.ptp(b.vertices, axis=0).max()
    vb = (b.vertices - b.vertices.min(axis=0)) * scale + a.vertices.max(axis=0) + 0.2 * np.ptp(a.vertices, axis=0).max()
    mesh = from_arrays(np.vstack([a.vertices, vb]), np.vstack([a.faces, b.faces + a.n_vertices]), path="two.off")
    assert mesh.n_components == 2
    part = np.r_[np.zeros(a.n_faces, np.int64), np.ones(b.n_faces, np.int64)]
    prepared = prepare_mesh(mesh, PrepSettings(work_faces=3000, features=FAST))
    assert prepared.simplified and prepared.work_mesh.n_components >= 2
    on_work = work_labels(prepared, part)
    # both objects survive and no triangle is mapped onto the other object
    assert np.all(on_work[prepared.to_work] == part)
    assert 0.2 < (on_work == 1).mean() < 0.8
    truth = np.r_[la, lb + la.max() + 1]
    assert prepare.transfer_accuracy(prepared, truth) > 0.97


def test_lost_part_is_caught_and_falls_back(psb_root, monkeypatch):
    """Bearing/348 loses a part at the decimator's default aggressiveness (area -16%): the check catches
    it; with the retry disabled the original mesh is used and a warning says why."""
    mesh = load_mesh(psb_root / "Bearing" / "348.off")
    monkeypatch.setattr(prepare, "_AGGRESSIVENESS", (7.0,))
    settings = PrepSettings(work_faces=4000, features=FAST)
    with pytest.warns(PreparationWarning, match="348.off.*surface area"):
        prepared = prepare_mesh(mesh, settings)
    assert not prepared.simplified and prepared.work_mesh is prepared.mesh
    assert "surface area" in prepared.warning
    np.testing.assert_array_equal(prepared.to_work, np.arange(mesh.n_faces))
    # the default retries a gentler setting and keeps the part
    monkeypatch.undo()
    with warnings.catch_warnings():
        warnings.simplefilter("error", PreparationWarning)
        prepared = prepare_mesh(mesh, settings)
    assert prepared.simplified and prepared.work_mesh.n_faces < mesh.n_faces
    assert abs(prepared.work_mesh.total_area / prepared.mesh.total_area - 1) < prepare.AREA_TOLERANCE


def test_work_mesh_is_cached():
    mesh = load_mesh(SAMPLES / "plier_214.off")
    first = prepare.work_mesh_for(mesh, 2500)
    key = cache.make_key("work_mesh", prepare.PREPARE_VERSION, mesh.content_hash, 2500)
    entry = cache.load("work_mesh", key)
    assert entry is not None
    np.testing.assert_array_equal(entry["faces"], first[0].faces)
    second = prepare.work_mesh_for(mesh, 2500)
    assert second[0].content_hash == first[0].content_hash
    np.testing.assert_array_equal(second[1], first[1])


def test_cancel_between_stages():
    mesh = load_mesh(SAMPLES / "glasses_52.off")
    calls = []

    def cancel_after(n):
        def cancel():
            calls.append(1)
            return len(calls) > n
        return cancel

    with pytest.raises(Cancelled):
        prepare_mesh(mesh, PrepSettings(features=FAST), cancel=cancel_after(0))
    seen = []
    calls.clear()
    with pytest.raises(Cancelled):
        prepare_mesh(mesh, PrepSettings(features=FAST), cancel=cancel_after(2),
                     progress=lambda stage, fraction: seen.append(stage))
    assert "features" in seen and "pyramid" not in seen


def test_cancel_inside_the_feature_computation_caches_nothing():
    """cancel() turning True inside the feature computation stops it at its next report (the stage never
    reports 1.0), and nothing new is written to the features cache."""
    import os
    from pathlib import Path

    base = load_mesh(SAMPLES / "glasses_52.off")
    mesh = from_arrays(base.vertices * (1.0, 1.013, 0.991), base.faces)  # a shape no test cached
    settings = PrepSettings(work_faces=None, features=FAST)
    root = Path(os.environ["SFCN_CACHE_DIR"])
    before = sorted(root.rglob("*.npz"))
    fractions = []

    def progress(stage, fraction):
        if stage == "features":
            fractions.append(fraction)

    with pytest.raises(Cancelled):
        # true once the computation reported twice (after the stage's 0.0 and the preparation's 0.1)
        prepare_mesh(mesh, settings, progress=progress, cancel=lambda: len(fractions) >= 4)
    assert len(fractions) == 4 and 0.1 < max(fractions) < 1.0, str(fractions)
    assert sorted(root.rglob("*.npz")) == before


def triangle_soup(n, seed=0):
    """n separate triangles scattered in a unit ball: n components."""
    rng = np.random.default_rng(seed)
    corners = rng.normal(size=(n, 1, 3)) + 0.05 * rng.normal(size=(n, 3, 3))
    return from_arrays(corners.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3), path="soup.off")


def test_triangle_soup_prepares_with_a_pyramid_about_its_size():
    """6,000 separate triangles: the pyramid joins the pieces by proximity edges, so h stays a small
    multiple of F (it was 6.1M nodes, one coarsest node per piece, before)."""
    mesh = triangle_soup(6000)
    assert mesh.n_components == 6000
    with pytest.warns(PreparationWarning, match="soup.off"):  # decimating a soup changes its area
        prepared = prepare_mesh(mesh, PrepSettings(features=FAST))
    f = prepared.work_mesh.n_faces
    assert f == 6000 and prepared.features.shape == (f, N_CHANNELS)
    assert f <= prepared.pyramid.h <= 4 * (-(-f // 1024) * 1024)


def test_too_fragmented_pyramid_is_refused(monkeypatch):
    """The safety net: a pyramid above the node limit raises a MeshError naming the mesh, not an
    out-of-memory later (the limit is lowered here: no real mesh reaches it now)."""
    monkeypatch.setattr(prepare, "MIN_NODE_LIMIT", 0)
    monkeypatch.setattr(prepare, "NODES_PER_FACE_LIMIT", 1)  # 600 nodes at most: h >= 1024 is refused
    mesh = triangle_soup(600)
    with pytest.raises(MeshError, match=r"soup.off: 600 triangles in 600 separate parts .* pyramid of \d+ nodes"):
        prepare_mesh(mesh, PrepSettings(features=FAST))


def test_a_mesh_smaller_than_one_coarsest_pyramid_node_is_prepared_with_a_warning():
    """The network's labels of a mesh that is mostly padding in its pyramid mean little: said, not hidden."""
    triangle = from_arrays(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]), path="triangle.off")
    with pytest.warns(PreparationWarning, match="triangle.off: only 1 triangle, fewer than the 1,024 slots"):
        prepared = prepare_mesh(triangle, PrepSettings(features=FAST))
    assert "only 1 triangle" in prepared.warning
    with warnings.catch_warnings():
        warnings.simplefilter("error", PreparationWarning)
        assert prepare_mesh(load_mesh(SAMPLES / "octopus_125.off"), PrepSettings(features=FAST)).warning is None


# -- big meshes: decimation in two halves at once ----------------------------------------------------
def _border_vertices(vertices, faces):
    """(B, 3) the coordinates of the vertices on open-border edges (edges of one triangle), sorted by row."""
    piece = from_arrays(vertices, faces)
    on_edge = np.bincount(piece.face_edges.reshape(-1), minlength=piece.edges.shape[0])
    ids = np.unique(piece.edges[on_edge == 1])
    return np.unique(piece.vertices[ids], axis=0)


def test_halves_split_every_triangle_once_at_the_median():
    mesh = load_mesh(SAMPLES / "chair_114.off")
    first, second = prepare.halves(mesh)
    assert abs(first.size - second.size) <= 1
    np.testing.assert_array_equal(np.sort(np.r_[first, second]), np.arange(mesh.n_faces))
    centroids = mesh.face_centroids
    axis = int(np.argmax(np.ptp(centroids, axis=0)))
    assert centroids[first, axis].max() <= centroids[second, axis].min()


def test_a_half_decimated_in_the_helper_process_keeps_its_cut_and_equals_one_done_here(monkeypatch, tmp_path):
    import tempfile

    mesh = load_mesh(SAMPLES / "chair_114.off")
    vertices, faces = prepare._piece(mesh, prepare.halves(mesh)[1])
    np.testing.assert_array_equal(np.unique(faces), np.arange(vertices.shape[0]))  # renumbered, none unused
    (tmp_path / "a temp dir").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "a temp dir"))  # its piece file's path has spaces
    helper = prepare._Helper()
    assert helper.start(vertices, faces, 800, 7.0)
    got = helper.result()
    helper.close()  # closing twice is harmless
    assert got is not None
    here = prepare._decimate(vertices, faces, 800, 7.0, preserve_border=True)
    np.testing.assert_array_equal(got[0], here[0])
    np.testing.assert_array_equal(got[1], here[1])
    assert here[1].shape[0] < faces.shape[0] / 2
    # every vertex of the cut (and of the chair's own open borders) is still there, unmoved
    border = _border_vertices(vertices, faces)
    assert border.shape[0] > 20
    kept = np.unique(here[0][np.unique(here[1])], axis=0)
    assert np.isin(border.view([("", border.dtype)] * 3), kept.view([("", kept.dtype)] * 3)).all()


def test_work_mesh_from_halves_passes_the_checks_and_keeps_the_labels(monkeypatch):
    """chair_114 (11,588 faces) taken the big-mesh way: a work mesh of its own (its own cache entry, so not
    the whole decimation's, found first), as good for the labels as the whole decimation's."""
    mesh, truth = _labelled(SAMPLES / "chair_114.off")
    settings = PrepSettings(work_faces=3000, features=FAST)
    whole = prepare_mesh(mesh, settings)
    monkeypatch.setattr(prepare, "PIECES_MIN_FACES", 10_000)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PreparationWarning)
        pieces = prepare_mesh(mesh, settings)
    work = pieces.work_mesh
    assert pieces.simplified and 2900 <= work.n_faces <= 3000
    assert work.content_hash != whole.work_mesh.content_hash
    assert abs(work.total_area / pieces.mesh.total_area - 1) < prepare.AREA_TOLERANCE
    assert prepare._check_simplified(pieces.mesh, work, pieces.to_work) is None
    key = cache.make_key("work_mesh", prepare.PREPARE_VERSION, pieces.mesh.content_hash, 3000, "pieces")
    np.testing.assert_array_equal(cache.load("work_mesh", key)["faces"], work.faces)
    assert prepare.transfer_accuracy(pieces, truth) > 0.97
    assert prepare.transfer_accuracy(pieces, truth) > prepare.transfer_accuracy(whole, truth) - 0.01
    # from the cache: the helper process started for it is not needed, and is gone
    again = prepare_mesh(mesh, settings)
    np.testing.assert_array_equal(again.work_mesh.faces, work.faces)
    assert _helper_processes() == []


def _helper_processes() -> list[str]:
    """The ids of this process's children that run the decimation helper (Linux /proc; empty elsewhere;
    other children, such as pytest-xvfb's X server, are left out)."""
    import os

    found = []
    for children in Path(f"/proc/{os.getpid()}/task").glob("*/children"):
        for pid in children.read_text().split():
            try:
                if b"fast_simplification" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    found.append(pid)
            except OSError:  # it ended meanwhile
                pass
    return found


def test_halves_decimated_here_when_the_helper_fails(monkeypatch, tmp_path):
    import sys
    import tempfile

    mesh = load_mesh(SAMPLES / "chair_114.off")
    alone = prepare.decimate_in_pieces(mesh, 1000, 7.0, helper=False)
    helped = prepare.decimate_in_pieces(mesh, 1000, 7.0)
    assert 990 <= alone[1].shape[0] <= 1000
    for a, b in zip(alone, helped):
        np.testing.assert_array_equal(a, b)
    # a helper that dies before it is handed its piece, one that fails on it, one that cannot start
    dead = prepare._Helper()
    dead.proc.kill()
    dead.proc.wait()
    assert not dead.start(*prepare._piece(mesh, prepare.halves(mesh)[1]), 500, 7.0)
    assert dead.result() is None
    monkeypatch.setattr(prepare, "_HELPER_SOURCE", "import sys; sys.stdin.readline(); sys.exit(3)")
    for a, b in zip(alone, prepare.decimate_in_pieces(mesh, 1000, 7.0)):
        np.testing.assert_array_equal(a, b)
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-python"))
    for a, b in zip(alone, prepare.decimate_in_pieces(mesh, 1000, 7.0)):
        np.testing.assert_array_equal(a, b)
    assert not list(Path(tempfile.gettempdir()).glob("sfcn-decimate-*"))  # no piece file left behind
    assert _helper_processes() == []
