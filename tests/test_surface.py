"""Triangles that are no surface of their own (`repair.surface_of`): a double-sided export, faces written
twice, triangles with a repeated corner, specks of debris and parts hidden inside closed parts are left out
of the windings, the work mesh and the graph cut, and take the labels of the surface they lie on; on the
bundled samples and model."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import SAMPLES

from sfcn_core import band, graphcut, metrics, pipeline, prepare
from sfcn_core.evaluate import truth_ids
from sfcn_core.labels import read_labels
from sfcn_core.mesh import from_arrays
from sfcn_core.read_mesh import load_mesh
from sfcn_core.repair import DEBRIS, ENCLOSED, REPEAT, REPEATED_CORNER, orient_faces, surface_of


@pytest.fixture(scope="module")
def models():
    return pipeline.load_models(None)


@pytest.fixture(scope="module")
def human():
    return load_mesh(SAMPLES / "human_9.off")


def _specks(mesh, n, size, seed=0):
    """(vertices, faces) of ``mesh`` with ``n`` lone triangles of ``size`` times the diagonal scattered in its
    bounding box, appended after its own."""
    rng = np.random.default_rng(seed)
    low, extent = mesh.vertices.min(axis=0), np.ptp(mesh.vertices, axis=0)
    corners = low + rng.random((n, 1, 3)) * extent + rng.normal(0, size * np.linalg.norm(extent), (n, 3, 3))
    faces = np.r_[mesh.faces, mesh.n_vertices + np.arange(3 * n).reshape(-1, 3)]
    return np.r_[mesh.vertices, corners.reshape(-1, 3)], faces


def _segment(mesh, models, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pipeline.segment(mesh, models, **kw)


@pytest.mark.parametrize("name", ["human_9", "chair_114", "airplane_74"])
def test_a_clean_mesh_is_its_own_surface(name):
    mesh = load_mesh(SAMPLES / f"{name}.off")
    surface = surface_of(mesh)
    assert surface.mesh is mesh and not surface.left_out.any()
    np.testing.assert_array_equal(surface.stands_for, np.arange(mesh.n_faces))


def test_a_double_sided_export_is_segmented_as_its_one_side(human, models):
    n = human.n_faces
    double = from_arrays(human.vertices, np.r_[human.faces, human.faces[:, ::-1]])
    surface = surface_of(double)
    np.testing.assert_array_equal(surface.why_left_out, np.r_[np.zeros(n), np.full(n, REPEAT)])
    np.testing.assert_array_equal(surface.mesh.faces, human.faces)
    np.testing.assert_array_equal(surface.stands_for, np.r_[np.arange(n), np.arange(n)])
    # the repeats are wound as the triangles they repeat: each the same corners in the same turn
    oriented = orient_faces(double)
    turned = [np.roll(oriented.faces[n:], k, axis=1) for k in range(3)]
    assert np.all(np.any([np.all(t == oriented.faces[:n], axis=1) for t in turned], axis=0))

    alone = _segment(human, models)
    seg = _segment(double, models)
    assert seg.category == alone.category == "Human"
    assert seg.prepared.work_mesh.n_faces == alone.prepared.work_mesh.n_faces
    np.testing.assert_allclose(seg.prepared.work_mesh.vertices, alone.prepared.work_mesh.vertices, atol=1e-9)
    np.testing.assert_array_equal(seg.labels, np.r_[alone.labels, alone.labels])
    np.testing.assert_array_equal(seg.predicted, np.r_[alone.predicted, alone.predicted])


def test_faces_written_twice_take_their_twins_labels(human, models):
    twice = np.random.default_rng(1).choice(human.n_faces, human.n_faces // 10, replace=False)
    mesh = from_arrays(human.vertices, np.r_[human.faces, human.faces[twice]])
    assert np.all(surface_of(mesh).why_left_out[human.n_faces:] == REPEAT)
    seg = _segment(mesh, models, category="Human")
    np.testing.assert_array_equal(seg.labels[human.n_faces:], seg.labels[twice])
    # the cut (full resolution and by band) runs on the surface, so no twin is cut apart from its triangle
    p = seg.prepared
    by_band = band.band_cut(p.mesh, p.work_mesh, p.to_work, seg.probabilities, seg.smoothness, seg.label_costs)
    np.testing.assert_array_equal(by_band.labels[human.n_faces:], by_band.labels[twice])
    alone = _segment(human, models, category="Human")
    assert np.mean(seg.labels[:human.n_faces] == alone.labels) > 0.99


def test_triangles_with_a_repeated_corner_are_left_out_and_named_in_the_warning(human):
    k = 40
    faces = np.r_[human.faces, np.c_[human.faces[:k, 0], human.faces[:k, 1], human.faces[:k, 1]]]
    mesh = from_arrays(human.vertices, faces, path="degenerate.off")
    surface = surface_of(mesh)
    assert np.all(surface.why_left_out[human.n_faces:] == REPEATED_CORNER)
    assert not surface.left_out[:human.n_faces].any()
    # each stands for the surface triangle whose centroid is nearest its own (by brute force here)
    gap = np.linalg.norm(mesh.face_centroids[human.n_faces:, None] - human.face_centroids[None], axis=2)
    np.testing.assert_array_equal(surface.stands_for[human.n_faces:], gap.argmin(axis=1))
    with pytest.warns(prepare.PreparationWarning, match="degenerate.off: left out 40 triangles with a repeated corner"):
        prepare.prepare_mesh(mesh)


def test_specks_of_debris_take_the_labels_of_the_surface_beneath(human, models):
    vertices, faces = _specks(human, 300, 1e-3)
    mesh = from_arrays(vertices, faces, path="specks.off")
    surface = surface_of(mesh)
    debris = surface.why_left_out == DEBRIS
    assert debris[human.n_faces:].mean() > 0.8 and not debris[:human.n_faces].any()
    # the specks kept are those that touch the surface (a corner within an edge's length of it): parts of it
    kept = human.n_faces + np.flatnonzero(~debris[human.n_faces:])
    gap = np.linalg.norm(vertices[faces[kept]].reshape(-1, 1, 3) - human.vertices[None], axis=2).min(axis=1)
    assert np.all(gap.reshape(-1, 3).min(axis=1) < human.edge_lengths.max())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        seg = pipeline.segment(mesh, models)
    assert any("triangles of specks apart from the surface" in str(w.message) for w in caught)
    assert seg.category == "Human"
    # the work mesh holds the surface and the specks that touch it, no debris
    assert seg.prepared.work_mesh.vertex_parts[0] <= 1 + kept.size < mesh.vertex_parts[0]
    specks = np.flatnonzero(debris)
    np.testing.assert_array_equal(seg.labels[specks], seg.labels[surface.parent[surface.stands_for[specks]]])
    alone = _segment(human, models)
    truth = read_labels(SAMPLES / "human_9_labels.txt", human)
    truth = truth_ids(truth.labels, truth.names, alone.label_names, "Human")
    on_surface = metrics.area_accuracy(human, seg.labels[:human.n_faces], truth)
    assert on_surface > metrics.area_accuracy(human, alone.labels, truth) - 0.01


def test_parts_that_are_the_shape_are_never_debris(human):
    # many specks that make up more than DEBRIS_MAX_SHARE of the area are the shape, not debris
    vertices, faces = _specks(human, 3000, 1e-2)
    mesh = from_arrays(vertices, faces)
    small = np.bincount(mesh.vertex_parts[1][faces[:, 0]], mesh.face_areas)
    assert small[1:].max() < 1e-3 * mesh.total_area  # each speck alone is under DEBRIS_SHARE
    why = surface_of(mesh).why_left_out
    assert not (why == DEBRIS).any()
    # those inside the closed human are hidden in it, the others kept (as VTK's signed distance has it, for
    # the specks whose corners are all clear of the surface on one side)
    hidden = why[human.n_faces:] == ENCLOSED
    depth = _vtk_depth(vertices[faces[human.n_faces:]].reshape(-1, 3), human).reshape(-1, 3)
    clear = np.all(depth < -1e-3, axis=1) | np.all(depth > 1e-3, axis=1)
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(hidden[clear], depth[clear, 0] < 0)
    assert 0 < hidden.sum() < hidden.size / 2
    assert not why[:human.n_faces].any()
    # a small part that touches the surface is a part of it (a button, an eye), not debris
    top = np.argmax(human.vertices[:, 1])
    hat = human.vertices[top] + np.array([[0.0, 1e-4, 0.0], [1e-3, 1e-3, 0.0], [0.0, 1e-3, 1e-3]])
    mesh = from_arrays(np.r_[human.vertices, hat], np.r_[human.faces, [human.n_vertices + np.arange(3)]])
    assert mesh.vertex_contacts[0].shape[0] > 0
    assert not surface_of(mesh).left_out.any()


def test_the_refiner_cuts_the_surface_and_labels_the_repeats_alike(human, models):
    seg = _segment(human, models, graphcut=False)
    one_side = seg.prepared.mesh
    double = from_arrays(one_side.vertices, np.r_[one_side.faces, one_side.faces[:, ::-1]])
    refined = graphcut.Refiner(double, np.r_[seg.probabilities, seg.probabilities]).refine(seg.smoothness)
    alone = graphcut.Refiner(one_side, seg.probabilities).refine(seg.smoothness)
    np.testing.assert_array_equal(refined, np.r_[alone, alone])


def _vtk_depth(points, mesh):
    """(N,) VTK's signed distance (vtkImplicitPolyDataDistance) of each of points  # (N, 3) to ``mesh``,
    whose windings are outward: negative inside."""
    import pyvista as pv

    surface = pv.PolyData(mesh.vertices, np.c_[np.full(mesh.n_faces, 3), mesh.faces].reshape(-1))
    return np.asarray(pv.PolyData(points).compute_implicit_distance(surface)["implicit_distance"])


def _vtk_inside(points, mesh):
    return _vtk_depth(points, mesh) < 0


def _ball(centre, radius):
    """(vertices, faces) of a closed icosphere."""
    import pyvista as pv

    ball = pv.Icosphere(radius=radius, center=centre, nsub=2)
    return np.asarray(ball.points), ball.faces.reshape(-1, 4)[:, 1:]


def _with(mesh, vertices, faces):
    return from_arrays(np.r_[mesh.vertices, vertices], np.r_[mesh.faces, faces + mesh.n_vertices])


def test_an_inner_wall_is_hidden_and_takes_the_labels_of_the_wall_outside(human, models):
    import pyvista as pv
    from scipy.spatial import cKDTree

    # hollowed as for printing: the level set 1% of the diagonal inside, from a grid of VTK's signed distance
    diag = np.linalg.norm(np.ptp(human.vertices, axis=0))
    low, high = human.vertices.min(axis=0) - 0.03 * diag, human.vertices.max(axis=0) + 0.03 * diag
    grid = pv.ImageData(dimensions=(40, 40, 40), spacing=(high - low) / 39, origin=low)
    grid = grid.compute_implicit_distance(pv.PolyData(human.vertices, np.c_[np.full(human.n_faces, 3), human.faces]))
    wall = grid.contour([-0.01 * diag], scalars="implicit_distance").triangulate().clean()
    faces = wall.faces.reshape(-1, 4)[:, 1:].copy()
    mixed = np.random.default_rng(2).random(len(faces)) < 0.3  # windings play no part
    faces[mixed] = faces[mixed, ::-1]
    hollow = _with(human, np.asarray(wall.points), faces)
    n, k = human.n_faces, len(faces)
    surface = surface_of(hollow)
    np.testing.assert_array_equal(surface.why_left_out, np.r_[np.zeros(n), np.full(k, ENCLOSED)])
    np.testing.assert_array_equal(surface.mesh.faces, human.faces)

    alone = _segment(human, models)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        seg = pipeline.segment(hollow, models)
    assert any(f"left out {k:,} triangles of parts hidden inside a closed part" in str(w.message) for w in caught)
    assert seg.category == alone.category == "Human"
    np.testing.assert_array_equal(seg.labels[:n], alone.labels)
    # each wall triangle takes the label of the outer triangle whose centroid is nearest its own
    _, nearest = cKDTree(human.face_centroids).query(hollow.face_centroids[n:])
    np.testing.assert_array_equal(seg.labels[n:], alone.labels[nearest])


def test_only_parts_all_inside_a_closed_part_are_hidden(human):
    import pyvista as pv

    diag = np.linalg.norm(np.ptp(human.vertices, axis=0))
    inner = human.vertices.mean(axis=0)  # the belly: inside a standing human
    deep = _ball(inner, 0.01 * diag)
    assert _vtk_inside(deep[0], human).all()
    top = human.vertices[np.argmax(human.vertices[:, 1])]
    straddling = _ball(top, 0.01 * diag)  # half out of the head
    outside = _vtk_inside(straddling[0], human)
    assert outside.any() and not outside.all()
    mesh = _with(_with(human, *deep), *straddling)
    why = surface_of(mesh).why_left_out
    n, k = human.n_faces, deep[1].shape[0]
    np.testing.assert_array_equal(why, np.r_[np.zeros(n), np.full(k, ENCLOSED), np.zeros(k)])
    # an open part hides nothing: the ball deep inside a human with a hole in the head is kept
    holed = from_arrays(human.vertices, human.faces[np.linalg.norm(human.face_centroids - top, axis=1) > 0.02 * diag])
    assert holed.border_edges.any()
    assert not surface_of(_with(holed, *deep)).left_out.any()
    # a ring: a ball in its hole is outside it, one inside its tube is hidden
    ring = pv.ParametricTorus(ringradius=1.0, crosssectionradius=0.3).triangulate().clean()
    torus = from_arrays(np.asarray(ring.points), ring.faces.reshape(-1, 4)[:, 1:])
    assert not torus.border_edges.any()
    in_hole, in_tube = _ball([0.0, 0.0, 0.0], 0.2), _ball([1.0, 0.0, 0.0], 0.1)
    why = surface_of(_with(_with(torus, *in_hole), *in_tube)).why_left_out
    m, k = torus.n_faces, in_hole[1].shape[0]
    np.testing.assert_array_equal(why, np.r_[np.zeros(m + k), np.full(k, ENCLOSED)])


def test_hundreds_of_parts_are_each_hidden_or_not_as_vtk_has_it(human):
    # enough points to be binned on a grid (`repair._ray_candidates`) rather than tried against every triangle
    n_balls = 300
    # each ball 0.05% of the area, all of them more than DEBRIS_MAX_SHARE: no debris (as in
    # test_parts_that_are_the_shape_are_never_debris)
    radius = np.sqrt(5e-4 * human.total_area / (4 * np.pi))
    rng = np.random.default_rng(4)
    centres = human.vertices.min(axis=0) + rng.random((n_balls, 3)) * np.ptp(human.vertices, axis=0)
    points, faces = _ball([0.0, 0.0, 0.0], radius)
    mesh = _with(human, (points[None] + centres[:, None]).reshape(-1, 3),
                 (faces[None] + len(points) * np.arange(n_balls)[:, None, None]).reshape(-1, 3))
    why = surface_of(mesh).why_left_out[human.n_faces:].reshape(n_balls, -1)
    assert np.all(why == why[:, :1]) and set(np.unique(why)) == {0, ENCLOSED}
    depth = _vtk_depth((points[None] + centres[:, None]).reshape(-1, 3), human).reshape(n_balls, -1)
    # a ball that crosses the surface, or another ball, is not hidden; one clear of both is hidden when inside
    apart = np.linalg.norm(centres[:, None] - centres[None], axis=2) + 3 * radius * np.eye(n_balls) > 2 * radius
    clear = (np.all(depth < -1e-3, axis=1) | np.all(depth > 1e-3, axis=1)) & apart.all(axis=1)
    assert clear.mean() > 0.8
    np.testing.assert_array_equal(why[clear, 0] == ENCLOSED, depth[clear, 0] < 0)
    assert 10 < (why[clear, 0] == ENCLOSED).sum() < clear.sum() - 10
