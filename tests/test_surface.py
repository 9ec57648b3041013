"""Triangles that are no surface of their own (`repair.surface_of`): a double-sided export, faces written
twice, triangles with a repeated corner and specks of debris are left out of the windings, the work mesh
and the graph cut, and take the labels of the surface they lie on; on the bundled samples and model."""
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
from sfcn_core.repair import DEBRIS, REPEAT, REPEATED_CORNER, orient_faces, surface_of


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
    assert not surface_of(mesh).left_out.any()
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
