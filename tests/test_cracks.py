"""Meshes refined in parts: T-junction cracks closed (`repair.zip_t_junctions`), windings and the graph cut
across them, and a work mesh of even density (`prepare.simplify`'s "evened" way), on the bundled samples."""
from __future__ import annotations

import numpy as np
import pytest

from sfcn_core import graphcut, prepare
from sfcn_core.features import FeatureSettings
from sfcn_core.mesh import from_arrays
from sfcn_core.read_mesh import load_mesh
from sfcn_core.repair import normalise_placement, orient_faces, zip_t_junctions
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")


def _half_refined(mesh, times):
    """``mesh`` with the triangles right of the median centroid midpoint-subdivided ``times`` times and
    the rest left alone, so the refined side's edge points are T-junctions on the other side's edges:
    (cracked mesh, refined (F',) bool, parent (F',) the triangle of ``mesh`` each comes from)."""
    x = mesh.face_centroids[:, 0]
    chosen = x > np.median(x)
    part = from_arrays(mesh.vertices, mesh.faces[chosen])
    for _ in range(times):
        part = prepare.subdivide(part)
    faces = np.r_[mesh.faces[~chosen], part.faces]
    parent = np.r_[np.flatnonzero(~chosen), np.tile(np.flatnonzero(chosen), 4 ** times)]
    refined = np.r_[np.zeros((~chosen).sum(), bool), np.ones(part.n_faces, bool)]
    return from_arrays(part.vertices, faces), refined, parent


def _flat_sheet():
    """A flat 8 x 6 grid of squares, each cut into two triangles, in z = 0."""
    xs, ys = np.meshgrid(np.arange(9.0), np.arange(7.0), indexing="ij")
    vertices = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    index = np.arange(xs.size).reshape(xs.shape)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    return from_arrays(vertices, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))


@pytest.mark.parametrize("name, times", [("human_9", 1), ("chair_114", 2)])
def test_t_junction_cracks_are_zipped_into_one_surface(name, times):
    mesh = load_mesh(SAMPLES / f"{name}.off")
    assert zip_t_junctions(mesh)[0] is mesh and not mesh.border_vertices.any()  # closed: nothing to do
    cracked, refined, _ = _half_refined(mesh, times)
    border = cracked.border_edges[cracked.face_edges]  # (F, 3): the sides no other triangle has
    assert border.any() and cracked.n_components > mesh.n_components
    zipped, parent = zip_t_junctions(cracked)
    assert not zipped.border_vertices.any()
    assert zipped.n_components == mesh.n_components
    # a coarse side with k points on it becomes k + 1 triangles, where the refined side has k + 1 sides
    assert zipped.n_faces - cracked.n_faces == border[refined].sum() - border[~refined].sum() > 0
    assert np.all(np.diff(parent) >= 0) and parent[-1] == cracked.n_faces - 1
    # the pieces tile their triangle, wound as it is
    np.testing.assert_allclose(np.bincount(parent, zipped.face_areas, minlength=cracked.n_faces),
                               cracked.face_areas, rtol=1e-9)
    assert np.all(np.einsum("ij,ij->i", zipped.face_normals, cracked.face_normals[parent]) > 0.999)
    np.testing.assert_array_equal(zipped.source_face, cracked.source_face[parent])
    np.testing.assert_array_equal(zipped.vertices, cracked.vertices)


def test_a_vertex_near_but_off_an_edge_is_no_t_junction():
    """Two squares side by side, the right one split at a point of the shared side's line moved off it by
    more than the tolerance: a gap, not a T-junction, so nothing is joined."""
    def two_squares(offset):
        vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0],
                             [1 + offset, 0.5, 0]], float)
        faces = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 6], [4, 5, 6], [5, 2, 6]])
        return from_arrays(vertices, faces)

    on_the_line = two_squares(0.0)
    zipped, parent = zip_t_junctions(on_the_line)
    assert zipped.n_components == 1 and parent.tolist() == [0, 0, 1, 2, 3, 4]
    assert zipped.faces[:2].tolist() == [[1, 6, 0], [6, 2, 0]]  # a fan from the far corner, wound as (0, 1, 2)
    off_the_line = two_squares(0.01)  # 1% of the side's length, ten times the tolerance
    assert zip_t_junctions(off_the_line)[0] is off_the_line
    # a flat triangle's far corner on its own side is not split onto it (no repeated corners)
    flat = from_arrays(np.array([[0, 0, 0], [2, 0, 0], [1, 0, 0], [5, 0, 0], [6, 0, 0], [5, 1, 0]], float),
                       np.array([[0, 1, 2], [3, 4, 5]]))
    zipped, _ = zip_t_junctions(flat)
    assert all(len(set(row)) == 3 for row in zipped.faces.tolist())


def test_orient_faces_decides_the_windings_across_a_crack():
    """A flat sheet refined on one side, that side wound the other way: flat, each side has no inside to
    go by, so only the crack tells them apart; the windings come out as one."""
    sheet = _flat_sheet()
    cracked, refined, _ = _half_refined(sheet, 1)
    broken = cracked.faces.copy()
    broken[refined] = broken[refined][:, ::-1]
    fixed = orient_faces(from_arrays(cracked.vertices, broken))
    normals_z = fixed.face_normals[:, 2]
    assert np.all(normals_z > 0.99) or np.all(normals_z < -0.99)


def test_the_graph_cut_smooths_across_a_crack():
    """human_9 refined on one side with noisy probabilities: the cut of the cracked mesh is the cut of
    the zipped one, each triangle labelled as its first piece; without the crack's pairs it differs."""
    cracked, _, _ = _half_refined(load_mesh(SAMPLES / "human_9.off"), 1)
    rng = np.random.default_rng(3)
    x = cracked.face_centroids[:, 0]
    side = (x > np.quantile(x, 0.45)).astype(int)  # the parts' border near the crack
    probabilities = rng.dirichlet(np.ones(3) * 0.7, cracked.n_faces)
    probabilities[np.arange(cracked.n_faces), side] += 0.6
    refined = graphcut.Refiner(cracked, probabilities).refine(3.0)
    zipped, parent = zip_t_junctions(cracked)
    first_piece = np.searchsorted(parent, np.arange(cracked.n_faces))
    on_zipped = graphcut.Refiner(zipped, probabilities[parent]).refine(3.0)
    np.testing.assert_array_equal(refined, on_zipped[first_piece])
    unary = graphcut.unary_costs(cracked, probabilities)
    apart, _ = graphcut.alpha_expansion(unary, cracked.face_adjacency, graphcut.smoothness_costs(cracked), 3.0,
                                        probabilities.argmax(axis=1))
    assert (apart != refined).sum() > 10


def _mean_area_ratio(prepared, refined_input):
    """Mean work-triangle area where the refined side is, over the mean where it is not."""
    votes = np.bincount(prepared.to_work, weights=refined_input * prepared.mesh.face_areas,
                        minlength=prepared.work_mesh.n_faces)
    total = np.bincount(prepared.to_work, weights=prepared.mesh.face_areas, minlength=prepared.work_mesh.n_faces)
    on_refined = votes > 0.5 * total
    areas = prepared.work_mesh.face_areas
    return areas[on_refined].mean() / areas[~on_refined & (total > 0)].mean()


def test_size_spread_of_even_and_half_refined_meshes():
    sheet = _flat_sheet()
    assert prepare.size_spread(sheet) == pytest.approx(1.0)
    assert prepare.size_spread(_half_refined(sheet, 1)[0]) == pytest.approx(2.0)
    assert prepare.size_spread(_half_refined(sheet, 2)[0]) == pytest.approx(4.0)
    human = load_mesh(SAMPLES / "human_9.off")
    assert prepare.size_spread(human) < prepare.UNEVEN_SPREAD < prepare.size_spread(_half_refined(human, 1)[0])


def test_an_even_mesh_keeps_the_whole_decimation():
    """human_9 split twice all over (84,384 even triangles) at 1,000 work faces: no evening, the work mesh
    is the whole mesh's decimation, as the bundled models' training meshes were made."""
    mesh = normalise_placement(prepare.subdivide(prepare.subdivide(load_mesh(SAMPLES / "human_9.off"))))
    assert mesh.n_faces >= prepare.EVEN_MIN_FACTOR * 1000 and prepare._ways(mesh, 1000)[0] == "whole"
    assert "evened" not in prepare._ways(mesh, 1000)
    work, _, problem = prepare.simplify(mesh, 1000)
    points, faces = prepare._compact(*prepare._decimate(mesh.vertices, mesh.faces, 1000, 7.0))
    assert problem is None
    np.testing.assert_array_equal(work.faces, faces)


def test_a_mesh_refined_in_part_gets_one_work_mesh_of_even_density(monkeypatch):
    """human_9 refined twice on one side (16 times as dense there; 44,832 triangles) at 1,000 work faces:
    one piece, every input triangle mapped, and work triangles of about one size on both sides, where
    the whole mesh's decimation keeps the refined side several times as dense."""
    mesh = load_mesh(SAMPLES / "human_9.off")
    cracked, refined, _ = _half_refined(mesh, 2)
    settings = prepare.PrepSettings(work_faces=1000, features=FeatureSettings(n_targets=64))
    assert cracked.n_faces >= prepare.EVEN_MIN_FACTOR * 1000
    evened = prepare.prepare_mesh(cracked, settings, use_cache=False)
    work = evened.work_mesh
    assert 900 <= work.n_faces <= 1000 and work.n_components == 1 and not work.border_vertices.any()
    assert evened.to_work.shape == (cracked.n_faces,) and evened.to_work.max() < work.n_faces
    assert prepare._check_simplified(evened.mesh, work, evened.to_work) is None
    assert 0.6 < _mean_area_ratio(evened, refined) < 1.6
    monkeypatch.setattr(prepare, "UNEVEN_SPREAD", float("inf"))
    whole = prepare.prepare_mesh(cracked, settings, use_cache=False)
    assert _mean_area_ratio(whole, refined) < 0.4


def test_evening_that_loses_a_part_falls_back_to_the_whole_decimation(monkeypatch):
    """chair_114 (11,588 faces) evened into cubes as big as its triangles: the thin rungs collapse and
    the checks fail, so the whole mesh is decimated (the work mesh of no evening), with no problem."""
    placed = normalise_placement(load_mesh(SAMPLES / "chair_114.off"))
    whole, _, _ = prepare.simplify(placed, 3000)
    monkeypatch.setattr(prepare, "EVEN_MIN_FACTOR", 1)
    monkeypatch.setattr(prepare, "UNEVEN_SPREAD", 1.0)
    monkeypatch.setattr(prepare, "EVEN_FACTOR", 0.9)
    assert prepare._ways(placed, 3000) == ["evened", "whole"]
    points, faces = prepare.cluster_vertices(placed, int(0.9 * 3000))
    assert from_arrays(points, faces).n_components > 1
    work, _, problem = prepare.simplify(placed, 3000)
    assert problem is None
    np.testing.assert_array_equal(work.faces, whole.faces)
