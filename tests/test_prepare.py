"""The shared preparation stage on real meshes: simplification, correspondence, label transfer, fallback."""
from __future__ import annotations

import warnings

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
from sfcn_core.repair import normalise_placement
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
    with pytest.warns(PreparationWarning, match="two.off: in 2 pieces apart from each other"):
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


def test_a_mesh_is_repaired_once_and_warned_about_each_time():
    mesh = load_mesh(SAMPLES / "human_9.off")
    flipped = from_arrays(mesh.vertices, mesh.faces[:, ::-1].copy(), path="flipped.off")  # inside out
    repaired, notes = prepare.repair_mesh(flipped)
    assert repaired is not flipped and len(notes) == 1 and "reversed 5,274 of 5,274 triangles" in notes[0]
    np.testing.assert_array_equal(repaired.faces, mesh.faces)
    again, notes_again = prepare.repair_mesh(flipped)
    assert again is repaired and notes_again == notes  # kept for the mesh object
    assert prepare.repair_mesh(repaired) == (repaired, ())  # a repaired mesh is its own repair
    settings = PrepSettings(work_faces=3000, features=FAST)
    for _ in range(2):  # the second preparation repairs nothing, and still says what was repaired
        with pytest.warns(PreparationWarning, match="flipped.off: reversed 5,274 of 5,274"):
            prepared = prepare_mesh(flipped, settings)
        assert prepared.mesh is repaired
    # another object with the same arrays is repaired on its own
    other = from_arrays(flipped.vertices, flipped.faces)
    assert prepare.repair_mesh(other)[0] is not repaired
    np.testing.assert_array_equal(prepare.repair_mesh(other)[0].faces, repaired.faces)


def test_seams_written_apart_are_welded_and_said_so():
    """human_9 in two halves, each with its own vertices, one half's moved by 1e-6 of the diagonal: the
    repair welds the seam (one piece again, the note counts the welded vertices) and the surface is the
    mesh's own."""
    mesh = load_mesh(SAMPLES / "human_9.off")
    half = (mesh.face_centroids[:, 0] > np.median(mesh.face_centroids[:, 0])).astype(int)
    diagonal = np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    vertices = np.r_[mesh.vertices, mesh.vertices + 1e-6 * diagonal]
    split = from_arrays(vertices, mesh.faces + half[:, None] * mesh.n_vertices, path="apart.off")
    repaired, notes = prepare.repair_mesh(split)
    on_seam = np.intersect1d(mesh.faces[half == 0], mesh.faces[half == 1]).size
    assert notes == (f"welded {on_seam:,} border vertices to others a hair away (within 1% of an edge's "
                     "length: seams whose two sides were written apart)",)
    assert repaired.n_components == mesh.n_components
    np.testing.assert_array_equal(repaired.face_adjacency, mesh.face_adjacency)


def test_parts_that_touch_get_one_work_mesh():
    """human_9 in two halves with their own vertices, one moved by 0.1% of the diagonal (too far for the
    weld): the work mesh is clustered with the contacts as edges, so it is one piece, where the whole
    mesh's decimation keeps the halves apart."""
    mesh = load_mesh(SAMPLES / "human_9.off")
    half = (mesh.face_centroids[:, 0] > np.median(mesh.face_centroids[:, 0])).astype(int)
    diagonal = np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    vertices = np.r_[mesh.vertices, mesh.vertices + 1e-3 * diagonal * np.array([0.6, 0.0, 0.8])]
    split = normalise_placement(from_arrays(vertices, mesh.faces + half[:, None] * mesh.n_vertices))
    assert split.vertex_contacts[0].shape[0] > 100 and prepare._ways(split, 1000) == ["evened", "whole"]
    work, to_work, problem = prepare.simplify(split, 1000)
    assert problem is None and 900 <= work.n_faces <= 1000
    assert work.n_components == mesh.n_components
    assert prepare._check_simplified(split, work, to_work) is None
    whole = from_arrays(*prepare._compact(*prepare._decimate(split.vertices, split.faces, 1000, 7.0)))
    assert whole.n_components > mesh.n_components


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


def test_a_mesh_of_few_triangles_is_prepared_with_a_warning_and_a_coseg_shape_without(coseg_root):
    """The labels of a mesh below `prepare.FEW_TRIANGLES` mean little: said, not hidden. A COSEG shape (1,000
    triangles, the resolution the bundled COSEG model trained on) is no such mesh and gets no warning; the
    same shape decimated below the limit does."""
    import fast_simplification

    triangle = from_arrays(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]), path="triangle.off")
    with pytest.warns(PreparationWarning, match="triangle.off: only 1 triangle, fewer than the 500 below which"):
        prepared = prepare_mesh(triangle, PrepSettings(features=FAST))
    assert "only 1 triangle" in prepared.warning
    vase = load_mesh(coseg_root / "Vases" / "shapes" / "0010.obj")
    assert vase.n_faces == 1000 < 1024  # under the pyramid's 1,024 slots of one coarsest node, where it warned before
    with warnings.catch_warnings():
        warnings.simplefilter("error", PreparationWarning)
        assert prepare_mesh(load_mesh(SAMPLES / "octopus_125.off"), PrepSettings(features=FAST)).warning is None
        assert prepare_mesh(vase, PrepSettings(features=FAST)).warning is None
    points, faces = fast_simplification.simplify(vase.vertices, vase.faces, target_reduction=0.6)
    assert len(faces) < prepare.FEW_TRIANGLES
    with pytest.warns(PreparationWarning, match=f"only {len(faces)} triangles, fewer than the 500"):
        prepare_mesh(from_arrays(points, faces, path="vase_low.obj"), PrepSettings(features=FAST))
    # a double-sided file counts its one side: the vase's 1,000 twice is no few, the decimated one's is
    double = from_arrays(vase.vertices, np.r_[vase.faces, vase.faces[:, ::-1]], path="double.obj")
    with pytest.warns(PreparationWarning) as caught:
        prepare_mesh(double, PrepSettings(features=FAST))
    assert [str(w.message) for w in caught] == ["double.obj: left out 1,000 repeated triangles (a double-sided "
                                                "export, or faces written twice): each takes the label of the "
                                                "surface where it lies"]
    with pytest.warns(PreparationWarning, match=f"only {len(faces)} triangles on its surface "
                                                f"\\({2 * len(faces)} in the file\\), fewer than the 500"):
        prepare_mesh(from_arrays(points, np.r_[faces, faces[:, ::-1]]), PrepSettings(features=FAST))


# -- big meshes: clustered, then decimated -------------------------------------------------------------
def _grid(n: int, z: float) -> tuple[np.ndarray, np.ndarray]:
    """A unit square at height z as an n x n grid of vertices: (n * n, 3) vertices, (2 (n-1)^2, 3) faces."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    vertices = np.c_[x.ravel(), y.ravel(), np.full(n * n, z)]
    ids = np.arange(n * n).reshape(n, n)
    a, b, c, d = ids[:-1, :-1].ravel(), ids[1:, :-1].ravel(), ids[1:, 1:].ravel(), ids[:-1, 1:].ravel()
    return vertices, np.r_[np.c_[a, b, c], np.c_[a, c, d]]


def test_clustering_joins_a_sheet_within_a_cube_but_never_two_sheets():
    """Two unit squares 0.002 apart (cubes of about 0.1: both pass through the same cubes): each square is
    clustered to a coarse grid of its own, the two stay separate surfaces, and no triangle is left with a
    repeated point or repeated whole."""
    (v0, f0), (v1, f1) = _grid(41, 0.0), _grid(41, 0.002)
    two = from_arrays(np.r_[v0, v1], np.r_[f0, f1 + v0.shape[0]])
    size = np.sqrt(two.total_area / (400 / 2))
    assert 0.09 < size < 0.11
    points, faces = prepare.cluster_vertices(two, 400)
    clustered = from_arrays(points, faces)
    assert clustered.n_components == 2
    assert 200 <= clustered.n_faces <= 800  # about the 400 asked for
    assert np.all(faces[:, [0, 1, 2]] != faces[:, [1, 2, 0]])
    assert np.unique(np.sort(faces, axis=1), axis=0).shape[0] == faces.shape[0]
    # each point is on its own square (a mean of that square's vertices only), inside the square
    heights = np.unique(np.round(points[np.unique(faces)][:, 2], 6))
    np.testing.assert_allclose(heights, [0.0, 0.002])
    assert points[:, :2].min() >= 0 and points[:, :2].max() <= 1
    # the surface is kept, but for its open border, whose points sit up to half a cube inside it
    assert 0.85 < clustered.total_area / two.total_area <= 1.0


def test_work_mesh_of_a_big_mesh_is_clustered_first_passes_the_checks_and_keeps_the_labels(monkeypatch):
    """human_9 split twice (84,384 faces) taken the big-mesh way at 1,000 work faces: a work mesh of its own
    (its own cache entry, so not the whole decimation's, found first), as good for the labels as the whole
    decimation's."""
    mesh, truth = _labelled(SAMPLES / "human_9.off")
    mesh, truth = prepare.subdivide(prepare.subdivide(mesh)), np.tile(truth, 16)
    settings = PrepSettings(work_faces=1000, features=FAST)
    whole = prepare_mesh(mesh, settings)
    monkeypatch.setattr(prepare, "CLUSTER_MIN_FACES", 10_000)
    assert mesh.n_faces >= 4 * prepare.CLUSTER_FACTOR * 1000
    with warnings.catch_warnings():
        warnings.simplefilter("error", PreparationWarning)
        clustered = prepare_mesh(mesh, settings)
    work = clustered.work_mesh
    assert clustered.simplified and 950 <= work.n_faces <= 1000
    assert work.content_hash != whole.work_mesh.content_hash
    assert abs(work.total_area / clustered.mesh.total_area - 1) < prepare.AREA_TOLERANCE
    assert prepare._check_simplified(clustered.mesh, work, clustered.to_work) is None
    key = cache.make_key("work_mesh", prepare.PREPARE_VERSION, clustered.mesh.content_hash, 1000, "clustered+whole")
    np.testing.assert_array_equal(cache.load("work_mesh", key)["faces"], work.faces)
    assert prepare.transfer_accuracy(clustered, truth) > 0.95
    assert prepare.transfer_accuracy(clustered, truth) > prepare.transfer_accuracy(whole, truth) - 0.01


def test_a_big_mesh_whose_clusters_lose_a_part_is_decimated_whole(monkeypatch):
    """chair_114 as it is (11,588 faces) clustered for 3,000 work faces: its cubes are as big as its
    triangles, the thin rungs collapse and the checks fail, so the whole mesh is decimated instead (the
    same work mesh as without clustering), with no warning."""
    mesh = load_mesh(SAMPLES / "chair_114.off")
    placed = normalise_placement(mesh)
    whole, _, _ = prepare.simplify(placed, 3000)
    points, faces = prepare.cluster_vertices(placed, prepare.CLUSTER_FACTOR * 3000)
    assert from_arrays(points, faces).n_components > 1  # the chair is one piece: parts were cut off
    monkeypatch.setattr(prepare, "CLUSTER_MIN_FACES", 1_000)
    monkeypatch.setattr(prepare, "CLUSTER_FACTOR", 0.9)  # clustered at the chair's own resolution
    work, to_work, problem = prepare.simplify(placed, 3000)
    assert problem is None
    np.testing.assert_array_equal(work.faces, whole.faces)
    np.testing.assert_array_equal(work.vertices, whole.vertices)


def test_a_mesh_whose_decimation_stalls_is_clustered_instead(monkeypatch):
    """PSB Bearing/343 split once (13,288 faces; flat CAD faces cut into thin triangles): the decimator stops
    far short of 200 triangles on the whole mesh, so the clustered mesh is decimated instead, and it reaches
    them and passes the checks, still below CLUSTER_MIN_FACES (evening, which would come first, is off)."""
    from conftest import PSB

    monkeypatch.setattr(prepare, "EVEN_MIN_FACTOR", 10 ** 9)
    mesh = normalise_placement(prepare.subdivide(load_mesh(PSB / "Bearing" / "343.off")))
    assert 4 * prepare.CLUSTER_FACTOR * 200 <= mesh.n_faces < prepare.CLUSTER_MIN_FACES
    _, stalled = prepare._decimate(mesh.vertices, mesh.faces, 200, 7.0)
    assert stalled.shape[0] > 10 * 200  # the whole mesh's decimation stops short
    work, to_work, problem = prepare.simplify(mesh, 200)
    assert problem is None
    assert 180 <= work.n_faces <= 250
    assert prepare._check_simplified(mesh, work, to_work) is None


def test_clustering_with_cubes_finer_than_the_triangles_keeps_every_triangle():
    """human_9 split three times (337,536 faces, 169k vertices) clustered into cubes far smaller than its
    edges: every vertex is a point of its own, so every triangle is kept, on the same corners (the duplicate
    test keys triangles by their three point ids in one integer: no two may collide)."""
    mesh = prepare.subdivide(prepare.subdivide(prepare.subdivide(load_mesh(SAMPLES / "human_9.off"))))
    points, faces = prepare.cluster_vertices(mesh, 1000 * mesh.n_faces)
    assert points.shape == mesh.vertices.shape
    assert faces.shape == mesh.faces.shape
    np.testing.assert_allclose(np.sort(points[faces].reshape(-1, 9), axis=0),
                               np.sort(mesh.vertices[mesh.faces].reshape(-1, 9), axis=0), rtol=0, atol=1e-12)


def test_clustering_a_mesh_too_long_for_one_cube_key_clusters_each_part_as_alone():
    """Two copies of human_9 a billion diagonals apart: the grid has more cubes than one int64 numbers, so
    cubes are compared by their three coordinates. The first copy clusters exactly as it does alone at the
    same cube size (same grid origin, its corner); no triangle joins the copies."""
    mesh = load_mesh(SAMPLES / "human_9.off")
    mesh = from_arrays(mesh.vertices - mesh.vertices.min(axis=0), mesh.faces)
    far = 1e9 * np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    both = from_arrays(np.r_[mesh.vertices, mesh.vertices + far], np.r_[mesh.faces, mesh.faces + mesh.n_vertices])
    n_faces = mesh.n_faces // 4  # cubes of the same size for both: the area doubles with the faces
    extent = np.ptp(both.vertices, axis=0) / np.sqrt(both.total_area / (n_faces / 2))  # cluster_vertices' cubes
    assert np.prod(extent) > 2.0 ** 62
    points, faces = prepare.cluster_vertices(both, n_faces)
    alone_points, alone_faces = prepare.cluster_vertices(mesh, n_faces // 2)
    triangles = points[faces]  # (T, 3, 3)
    first = triangles[:, :, 0].max(axis=1) < far / 2
    assert np.all(triangles[~first, :, 0].min(axis=1) > far / 2)  # no triangle spans the gap
    assert 0 < first.sum() < len(faces)
    np.testing.assert_array_equal(triangles[first], alone_points[alone_faces])


def test_a_mesh_of_several_objects_apart_is_prepared_with_a_warning():
    """Two shapes side by side are read as one, at one shape's resolution: said, not hidden; a small piece
    beside the shape (under `prepare.PIECE_SHARE` of the area) is no second object."""
    human = load_mesh(SAMPLES / "human_9.off")
    v, f = human.vertices, human.faces
    beside = np.array([1.5 * np.ptp(v[:, 0]), 0.0, 0.0])
    two = from_arrays(np.r_[v, v + beside], np.r_[f, f + len(v)], path="two.off")
    with pytest.warns(PreparationWarning, match="two.off: in 2 pieces apart from each other, each over 10% of the"):
        prepare_mesh(two, PrepSettings(features=FAST))
    small = (v - v.mean(axis=0)) * 0.2 + v.mean(axis=0) + beside  # 4% of the human's area
    with_small = from_arrays(np.r_[v, small], np.r_[f, f + len(v)])
    assert 0.03 < with_small.face_areas[len(f):].sum() / with_small.total_area < prepare.PIECE_SHARE
    assert "pieces apart" not in (prepare_mesh(with_small, PrepSettings(features=FAST)).warning or "")
