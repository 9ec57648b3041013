"""sfcn_core.mesh, the readers (sfcn_core.read_mesh and read_off/read_ply/read_obj) and sfcn_core.repair on
real PSB meshes and on messy meshes made from them (quads, holes, duplicates, non-manifold edges, several
components, triangle strips), in every file format, and on broken files."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sfcn_core.errors import SFCNError
from sfcn_core.mesh import MeshError, from_arrays, from_polygons
from sfcn_core.read_mesh import load_mesh
from sfcn_core.repair import (
    corner_normal_angle,
    implicit_smooth,
    is_noisy,
    median_normal_angle,
    merge_coincident_vertices,
    normalise_placement,
    offset_correlation,
    orient_faces,
    taubin_smooth,
    weld_close_vertices,
)
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")
SAMPLE_NAMES = ["human_9", "octopus_125", "glasses_52", "chair_114", "airplane_74", "plier_214"]


# -- writers for test files (independent of the code under test) ------------------------------
def write_off(path, vertices, polygons, trailing=""):
    lines = ["OFF", f"{len(vertices)} {len(polygons)} 0"]
    lines += [" ".join(repr(float(c)) for c in v) for v in vertices]
    lines += [" ".join(map(str, [len(p), *p])) for p in polygons]
    Path(path).write_text("\n".join(lines) + "\n" + trailing)
    return Path(path)


def write_ply_ascii(path, vertices, polygons, labels=None):
    head = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property double x",
            "property double y", "property double z", f"element face {len(polygons)}",
            "property list uchar int vertex_indices"]
    if labels is not None:
        head.append("property int label")
    rows = [" ".join(repr(float(c)) for c in v) for v in vertices]
    for k, p in enumerate(polygons):
        rows.append(" ".join(map(str, [len(p), *p] + ([int(labels[k])] if labels is not None else []))))
    Path(path).write_text("\n".join(head + ["end_header"] + rows) + "\n")
    return Path(path)


def write_ply_binary(path, vertices, polygons, big_endian=False):
    e = ">" if big_endian else "<"
    head = ["ply", f"format binary_{'big' if big_endian else 'little'}_endian 1.0", "comment test file",
            f"element vertex {len(vertices)}", "property float x", "property float y", "property float z",
            "property uchar quality", f"element face {len(polygons)}", "property uchar flags",
            "property list uchar int vertex_indices", "property float weight"]
    body = [struct.pack(f"{e}fffB", *map(float, v), 7) for v in vertices]
    body += [struct.pack(f"{e}BB{len(p)}if", 1, len(p), *p, 0.5) for p in polygons]
    Path(path).write_bytes(("\n".join(head + ["end_header"]) + "\n").encode() + b"".join(body))
    return Path(path)


def write_obj(path, vertices, polygons, style="plain"):
    lines = ["# test OBJ", "mtllib none.mtl", "o part"]
    lines += ["v " + " ".join(repr(float(c)) for c in v) for v in vertices]
    lines += ["vt 0.5 0.5", "vn 0 0 1", "usemtl skin", "s off"]
    n = len(vertices)
    for p in polygons:
        if style == "slashes":
            lines.append("f " + " ".join(f"{i + 1}/1/1" for i in p))
        elif style == "negative":
            lines.append("f " + " ".join(f"{i - n}//1" for i in p))
        else:
            lines.append("f " + " ".join(str(i + 1) for i in p))
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)

def write_ply_strips(path, vertices, strips, fmt="ascii", one_row=True):
    """A PLY whose surface is an ``element tristrips`` with ``property list int int vertex_indices``: one row
    with the strips separated by -1, the Stanford scans' layout (``one_row``), or one row per strip."""
    rows = [[i for s in strips for i in [*s, -1]]] if one_row else [list(s) for s in strips]
    head = ["ply", f"format {fmt} 1.0", f"element vertex {len(vertices)}", "property float x", "property float y",
            "property float z", f"element tristrips {len(rows)}", "property list int int vertex_indices", "end_header"]
    if fmt == "ascii":
        body = [" ".join(repr(float(c)) for c in v) for v in vertices]
        body += [" ".join(map(str, [len(r), *r])) for r in rows]
        Path(path).write_text("\n".join(head + body) + "\n")
        return Path(path)
    e = ">" if fmt == "binary_big_endian" else "<"
    body = [struct.pack(f"{e}fff", *map(float, v)) for v in vertices]
    body += [struct.pack(f"{e}i{len(r)}i", len(r), *r) for r in rows]
    Path(path).write_bytes(("\n".join(head) + "\n").encode() + b"".join(body))
    return Path(path)


def canonical(triangles):
    """Rotate each triangle so its smallest index comes first (keeps orientation), rows sorted."""
    t = np.asarray(triangles)
    r = np.argmin(t, axis=1)
    rolled = np.stack([t[np.arange(len(t)), (r + k) % 3] for k in range(3)], axis=1)
    return rolled


def merge_into_quads(mesh, same_label=None):
    """Merge pairs of edge-adjacent triangles into quads, in the order the first triangle appears.

    Returns polygons (list of index lists, tris and quads) and, per polygon, the original triangle ids;
    each quad starts at an end of the shared edge, so its fan gives back the two original triangles."""
    faces = mesh.faces
    used = np.zeros(mesh.n_faces, dtype=bool)
    partner = np.full(mesh.n_faces, -1)
    for a, b in mesh.face_adjacency:
        if used[a] or used[b] or (same_label is not None and same_label[a] != same_label[b]):
            continue
        used[a] = used[b] = True
        partner[a], partner[b] = b, -2
    polygons, members = [], []
    for t in range(mesh.n_faces):
        if partner[t] == -2:
            continue
        if partner[t] == -1:
            polygons.append(faces[t].tolist())
            members.append([t])
            continue
        a, b = faces[t], faces[partner[t]]
        for k in range(3):  # rotate a to (p, u, v) with u->v the shared edge
            p, u, v = a[k], a[(k + 1) % 3], a[(k + 2) % 3]
            if u in b and v in b:
                break
        q = [x for x in b if x != u and x != v][0]
        polygons.append([int(u), int(q), int(v), int(p)])
        members.append([int(partner[t]), t])  # the fan gives (u, q, v) from b first, then (u, v, p) from a
    return polygons, members


@pytest.fixture(scope="module")
def octopus():
    return load_mesh(SAMPLES / "octopus_125.off")


@pytest.fixture(scope="module")
def quad_case(octopus):
    polygons, members = merge_into_quads(octopus)
    return octopus, polygons, members


# -- real files ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SAMPLE_NAMES)
def test_samples_match_trimesh_reader(name):
    path = SAMPLES / f"{name}.off"
    mesh = load_mesh(path)
    reference = trimesh.load(str(path), process=False)
    np.testing.assert_array_equal(mesh.faces, reference.faces)
    np.testing.assert_allclose(mesh.vertices, reference.vertices)
    np.testing.assert_array_equal(mesh.source_face, np.arange(mesh.n_faces))
    assert mesh.n_source_faces == mesh.n_faces
    assert mesh.faces.dtype == np.int64 and mesh.vertices.dtype == np.float64
    np.testing.assert_allclose(mesh.face_areas, reference.area_faces, rtol=1e-9, atol=1e-15)
    assert mesh.n_components == 1
    # closed manifold: every edge on exactly two faces, so A = E = 3F/2
    assert mesh.face_adjacency.shape == (mesh.n_faces * 3 // 2, 2)


@pytest.mark.parametrize("name", ["airplane.ply", "ant.ply", "nut.ply", "sphere.ply"])
def test_ply_files_from_elsewhere_match_vtk(name):
    import pyvista
    from pyvista import examples

    path = Path(examples.__file__).parent / name  # real PLYs that ship inside the pyvista wheel
    mesh = load_mesh(path)
    reference = pyvista.read(str(path))
    np.testing.assert_allclose(mesh.vertices, reference.points, rtol=1e-6)
    np.testing.assert_array_equal(mesh.faces, reference.regular_faces)


def test_trailing_meshlab_text_is_ignored(tmp_path, octopus):
    script = "\n<!DOCTYPE FilterScript>\n<FilterScript>\n <filter name=\"Remove Duplicate Faces\"/>\n</FilterScript>\n"
    path = write_off(tmp_path / "tail.off", octopus.vertices, octopus.faces.tolist(), trailing=script)
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.faces, octopus.faces)


def test_psb_files_with_trailing_text_load(psb_root):
    with_tail = []
    for path in sorted(psb_root.glob("*/*.off")):
        text = path.read_text(errors="replace")
        if "FilterScript" in text or "<" in text[-2000:]:
            with_tail.append(path)
        if len(with_tail) == 3:
            break
    assert with_tail, "expected PSB files with a MeshLab script after the mesh"
    for path in with_tail:
        mesh = load_mesh(path)
        n_vertices, n_faces = map(int, path.read_text(errors="replace").split()[1:3])
        assert (mesh.n_vertices, mesh.n_faces) == (n_vertices, n_faces)


# -- polygons -------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["off", "ply_ascii", "ply_binary", "ply_big_endian", "obj", "obj_slashes",
                                 "obj_negative"])
def test_quads_are_fanned_back_into_the_original_triangles(tmp_path, quad_case, fmt):
    mesh, polygons, members = quad_case
    n_quads = sum(len(p) == 4 for p in polygons)
    assert n_quads > 0.4 * mesh.n_faces / 2
    path = {
        "off": lambda: write_off(tmp_path / "q.off", mesh.vertices, polygons),
        "ply_ascii": lambda: write_ply_ascii(tmp_path / "q.ply", mesh.vertices, polygons),
        "ply_binary": lambda: write_ply_binary(tmp_path / "q.ply", mesh.vertices, polygons),
        "ply_big_endian": lambda: write_ply_binary(tmp_path / "q.ply", mesh.vertices, polygons, big_endian=True),
        "obj": lambda: write_obj(tmp_path / "q.obj", mesh.vertices, polygons),
        "obj_slashes": lambda: write_obj(tmp_path / "q.obj", mesh.vertices, polygons, "slashes"),
        "obj_negative": lambda: write_obj(tmp_path / "q.obj", mesh.vertices, polygons, "negative"),
    }[fmt]()
    loaded = load_mesh(path)
    assert loaded.n_source_faces == len(polygons)
    assert loaded.n_faces == mesh.n_faces
    tol = 1e-6 if "binary" in fmt or "endian" in fmt else 0
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, rtol=tol, atol=tol)
    # triangles of polygon s are, in order, the original triangles merged into it
    expected_tris = np.concatenate([mesh.faces[m] for m in members])
    np.testing.assert_array_equal(canonical(loaded.faces), canonical(expected_tris))
    np.testing.assert_array_equal(loaded.source_face, np.repeat(np.arange(len(polygons)), [len(m) for m in members]))
    # same surface as an independent reader's: VTK for PLY (trimesh cannot read binary PLY with mixed
    # polygon sizes), trimesh for OFF and OBJ
    if fmt.startswith("ply"):
        import pyvista

        reference = pyvista.read(str(path))
        assert [list(p) for p in reference.irregular_faces] == polygons
        np.testing.assert_allclose(reference.points, loaded.vertices, rtol=1e-6, atol=1e-6)
        # our triangles of each polygon are a fan over exactly that polygon's corners
        corners = np.concatenate([np.sort(p) for p in polygons])
        ours = [np.unique(t) for t in np.split(loaded.faces, np.flatnonzero(np.diff(loaded.source_face)) + 1)]
        np.testing.assert_array_equal(np.concatenate(ours), corners)
    else:
        reference = trimesh.load(str(path), process=False, force="mesh")
        assert len(reference.faces) == loaded.n_faces
        assert np.isclose(reference.area, loaded.total_area, rtol=1e-5)


def test_source_face_round_trip_of_values(quad_case, tmp_path):
    mesh, polygons, members = quad_case
    loaded = load_mesh(write_off(tmp_path / "q.off", mesh.vertices, polygons))
    per_polygon = np.arange(len(polygons)) * 3 + 1
    per_triangle = loaded.from_source_faces(per_polygon)
    assert per_triangle.shape == (loaded.n_faces,)
    np.testing.assert_array_equal(loaded.to_source_faces(per_triangle), per_polygon)
    with pytest.raises(ValueError, match=str(loaded.n_source_faces)):
        loaded.from_source_faces(per_polygon[:-1])


@pytest.mark.parametrize("big_endian", [False, True])
def test_binary_ply_of_triangles_and_one_odd_row(tmp_path, octopus, big_endian):
    """A binary PLY of triangles only (read as one block of equal rows) gives the file's triangles in order;
    the same file with its last row a quad (rows of two sizes) and with its last byte cut off do not take
    that way and give the fanned quad and an error."""
    faces = octopus.faces.tolist()
    loaded = load_mesh(write_ply_binary(tmp_path / "t.ply", octopus.vertices, faces, big_endian))
    np.testing.assert_array_equal(loaded.faces, octopus.faces)
    np.testing.assert_allclose(loaded.vertices, octopus.vertices, rtol=1e-6, atol=1e-6)
    quad = faces[:-1] + [faces[-1] + [faces[0][0]]]
    mixed = load_mesh(write_ply_binary(tmp_path / "q.ply", octopus.vertices, quad, big_endian))
    np.testing.assert_array_equal(mixed.faces[:-2], octopus.faces[:-1])
    np.testing.assert_array_equal(mixed.faces[-2:], [quad[-1][:3], [quad[-1][0], *quad[-1][2:]]])
    np.testing.assert_array_equal(mixed.source_face[-3:], [len(quad) - 2, len(quad) - 1, len(quad) - 1])
    cut = tmp_path / "cut.ply"
    cut.write_bytes((tmp_path / "t.ply").read_bytes()[:-1])
    with pytest.raises(MeshError, match="ends early"):
        load_mesh(cut)


def test_polygons_of_many_sizes(tmp_path):
    ring = 7
    angles = np.linspace(0, 2 * np.pi, ring, endpoint=False)
    vertices = np.c_[np.cos(angles), np.sin(angles), np.zeros(ring)]
    vertices = np.r_[vertices, vertices + (3, 0, 0), [[6, 0, 0], [7, 0, 0], [6, 1, 0]]]
    polygons = [list(range(ring)), [ring + i for i in range(5)], [14, 15, 16]]
    for path in (write_off(tmp_path / "p.off", vertices, polygons),
                 write_ply_binary(tmp_path / "p.ply", vertices, polygons),
                 write_obj(tmp_path / "p.obj", vertices, polygons)):
        mesh = load_mesh(path)
        np.testing.assert_array_equal(mesh.source_face, [0] * 5 + [1] * 3 + [2])
        np.testing.assert_array_equal(mesh.faces[:5, 0], 0)  # a fan around the first corner
        np.testing.assert_array_equal(mesh.faces[:5, 1:], [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]])
        heptagon_area = 0.5 * ring * np.sin(2 * np.pi / ring)
        assert np.isclose(mesh.face_areas[:5].sum(), heptagon_area, rtol=1e-6)


# -- messy topology -------------------------------------------------------------------------------
def test_duplicate_and_degenerate_faces_keep_correspondence(tmp_path, octopus):
    f = octopus.faces
    extra = [f[0].tolist(), f[10].tolist(), [f[5][0], f[5][0], f[5][1]], [f[7][0], f[7][1], f[7][0]]]
    mid = octopus.vertices[f[3][:2]].mean(axis=0)  # a zero-area sliver: a vertex on an edge's midpoint
    vertices = np.r_[octopus.vertices, [mid]]
    extra.append([int(f[3][0]), int(f[3][1]), octopus.n_vertices])
    mesh = load_mesh(write_off(tmp_path / "dup.off", vertices, f.tolist() + extra))
    assert mesh.n_faces == octopus.n_faces + 5 == mesh.n_source_faces
    np.testing.assert_array_equal(mesh.source_face, np.arange(mesh.n_faces))
    np.testing.assert_array_equal(mesh.faces[-5:-3], [f[0], f[10]])
    assert np.all(mesh.face_areas[-3:] < 1e-12)
    assert np.all(np.isfinite(mesh.face_normals))
    np.testing.assert_allclose(np.linalg.norm(mesh.face_normals, axis=1), 1.0)
    np.testing.assert_allclose(mesh.face_normals[-5], mesh.face_normals[0])
    pairs = {tuple(p) for p in mesh.face_adjacency.tolist()}
    assert (0, octopus.n_faces) in pairs  # a duplicate neighbours its original
    assert not any(a == b for a, b in pairs)
    assert np.all(np.isfinite(mesh.face_adjacency_angle))
    assert mesh.n_components == 1


def test_edges_and_components_equal_the_row_unique_and_csgraph_on_shuffled_pieces():
    """`Mesh.edges`/`face_edges` against np.unique over rows, `face_components` against scipy's csgraph, on
    five real samples side by side (several components), faces shuffled so components interleave."""
    import scipy.sparse.csgraph

    parts = [load_mesh(SAMPLES / f"{name}.off") for name in SAMPLE_NAMES[:5]]
    offsets = np.cumsum([0] + [p.n_vertices for p in parts])
    vertices = np.concatenate([p.vertices + (3 * i, 0, 0) for i, p in enumerate(parts)])
    faces = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    faces = faces[np.random.default_rng(3).permutation(len(faces))]
    mesh = from_arrays(vertices, faces)
    sides = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    edges, side_edge = np.unique(sides, axis=0, return_inverse=True)
    np.testing.assert_array_equal(mesh.edges, edges)
    np.testing.assert_array_equal(mesh.face_edges, side_edge.reshape(-1, 3))
    n, labels = scipy.sparse.csgraph.connected_components(mesh.face_adjacency_matrix, directed=False)
    assert mesh.n_components == n >= len(parts)
    np.testing.assert_array_equal(mesh.face_components, labels)


def test_non_manifold_edge_connects_every_face_on_it(tmp_path, octopus):
    f = octopus.faces
    u, v = int(f[0][0]), int(f[0][1])
    tip = octopus.vertices[[u, v]].mean(axis=0) + (0, 0, 0.3)
    vertices = np.r_[octopus.vertices, [tip]]
    mesh = load_mesh(write_off(tmp_path / "fin.off", vertices, f.tolist() + [[u, v, octopus.n_vertices]]))
    fin = octopus.n_faces
    on_edge = [i for i in range(octopus.n_faces) if {u, v} <= set(f[i].tolist())] + [fin]
    assert len(on_edge) == 3
    pairs = {tuple(p) for p in mesh.face_adjacency.tolist()}
    for i in range(3):
        for j in range(i + 1, 3):
            assert (min(on_edge[i], on_edge[j]), max(on_edge[i], on_edge[j])) in pairs
    assert len(pairs) == octopus.n_faces * 3 // 2 + 2
    assert mesh.n_components == 1
    assert mesh.face_adjacency_matrix.shape == (fin + 1, fin + 1)
    assert mesh.face_adjacency_matrix[fin].nnz == 2


def test_holes_and_several_components(tmp_path, octopus):
    keep = np.ones(octopus.n_faces, dtype=bool)
    keep[np.arange(0, octopus.n_faces, 97)] = False  # holes
    holed = octopus.faces[keep]
    second = load_mesh(SAMPLES / "glasses_52.off")
    vertices = np.r_[octopus.vertices, second.vertices + (10, 0, 0)]
    faces = np.r_[holed, second.faces + octopus.n_vertices]
    mesh = load_mesh(write_ply_ascii(tmp_path / "two.ply", vertices, faces.tolist()))
    assert mesh.n_faces == len(faces)
    comps = mesh.face_components
    n_first = int(keep.sum())
    assert len(set(comps[:n_first])) >= 1 and not set(comps[:n_first]) & set(comps[n_first:])
    assert mesh.n_components == len(set(comps[:n_first])) + second.n_components
    sides = np.sort(mesh.faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    _, per_edge = np.unique(sides, axis=0, return_counts=True)
    assert (per_edge == 1).sum() == 3 * (~keep).sum()  # each hole's three sides are boundary edges
    assert mesh.face_adjacency.shape[0] == (per_edge == 2).sum()


# -- placement --------------------------------------------------------------------------------
def test_normalise_placement_gives_a_fixed_area_about_the_centroid(octopus):
    from sfcn_core.repair import PLACEMENT_AREA

    moved = from_arrays(octopus.vertices * 250.0 + (1e4, -3e3, 7.0), octopus.faces)
    placed = normalise_placement(moved)
    assert placed.total_area == pytest.approx(PLACEMENT_AREA, rel=1e-12)
    centroid = (placed.face_areas[:, None] * placed.face_centroids).sum(axis=0)
    np.testing.assert_allclose(centroid, 0.0, atol=1e-12)
    np.testing.assert_array_equal(placed.faces, moved.faces)
    # the same shape: every length scaled by one factor
    ratio = placed.edge_lengths / moved.edge_lengths
    np.testing.assert_allclose(ratio, np.sqrt(PLACEMENT_AREA / moved.total_area), rtol=1e-9)
    assert normalise_placement(placed) is placed
    flat = from_arrays(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    assert normalise_placement(flat) is flat  # no area to scale by


def test_cross_products_and_centroids_are_the_numbers_of_the_corner_array(octopus):
    # computed column by column for speed: the same floating-point numbers as the plain (F, 3, 3) forms
    mesh = from_arrays(octopus.vertices * 1e3 + 7.0, octopus.faces)
    corners = mesh.vertices[mesh.faces]
    ab, ac = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    plain = np.stack([ab[:, 1] * ac[:, 2] - ab[:, 2] * ac[:, 1], ab[:, 2] * ac[:, 0] - ab[:, 0] * ac[:, 2],
                      ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]], axis=1)
    np.testing.assert_array_equal(mesh.triangles_cross, plain)
    np.testing.assert_allclose(mesh.triangles_cross, np.cross(ab, ac), rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(mesh.face_centroids, corners.mean(axis=1))
    assert mesh.triangles_cross.flags.c_contiguous and mesh.face_centroids.flags.c_contiguous


# -- split vertices ---------------------------------------------------------------------------
def _position_triangles(mesh):
    return mesh.vertices[mesh.faces]  # (F, 3, 3): what the triangles are, whatever the vertex numbering


@pytest.mark.parametrize("kind", ["seams", "soup"])
def test_split_vertices_are_joined_again(octopus, kind):
    assert merge_coincident_vertices(octopus) is octopus
    if kind == "seams":  # three slabs, each with its own copies of the vertices (as UV seams split them)
        slab = np.digitize(octopus.face_centroids[:, 1], np.quantile(octopus.face_centroids[:, 1], [0.3, 0.6]))
        vertices = np.tile(octopus.vertices, (3, 1))
        faces = octopus.faces + slab[:, None] * octopus.n_vertices
    else:  # every triangle its own three corners
        vertices = octopus.vertices[octopus.faces.reshape(-1)]
        faces = np.arange(3 * octopus.n_faces).reshape(-1, 3)
    split = from_arrays(vertices, faces, source_face=octopus.source_face[::-1].copy())
    assert split.n_components > octopus.n_components and split.face_adjacency.shape[0] < octopus.face_adjacency.shape[0]
    joined = merge_coincident_vertices(split)
    assert joined.n_vertices == octopus.n_vertices and joined.n_components == octopus.n_components
    assert joined.face_adjacency.shape[0] == octopus.face_adjacency.shape[0]
    np.testing.assert_array_equal(_position_triangles(joined), _position_triangles(octopus))
    np.testing.assert_array_equal(joined.source_face, split.source_face)


@pytest.mark.parametrize("apart", [1e-7, 1e-5])
def test_seams_whose_sides_were_written_apart_are_welded(octopus, apart):
    """Three slabs with their own copies of the vertices, every copy moved by up to ``apart`` of the
    diagonal (a seam whose sides were computed or rounded apart): no coordinate is shared, so the exact
    merge joins nothing; the weld makes the same surface as the unsplit mesh, edge for edge."""
    slab = np.digitize(octopus.face_centroids[:, 1], np.quantile(octopus.face_centroids[:, 1], [0.3, 0.6]))
    diagonal = np.linalg.norm(np.ptp(octopus.vertices, axis=0))
    vertices = np.tile(octopus.vertices, (3, 1))
    vertices += np.random.default_rng(1).uniform(-apart, apart, vertices.shape) * diagonal
    split = from_arrays(vertices, octopus.faces + slab[:, None] * octopus.n_vertices)
    assert merge_coincident_vertices(split) is split and split.n_components > octopus.n_components
    welded = weld_close_vertices(split)
    assert welded.n_components == octopus.n_components
    np.testing.assert_array_equal(welded.face_adjacency, octopus.face_adjacency)
    np.testing.assert_array_equal(welded.faces % octopus.n_vertices, octopus.faces)
    np.testing.assert_array_equal(welded.source_face, split.source_face)


def test_welding_leaves_closed_holed_and_sliver_meshes_alone(octopus):
    assert weld_close_vertices(octopus) is octopus
    keep = np.arange(octopus.n_faces) % 53 != 0
    holed = from_arrays(octopus.vertices, octopus.faces[keep])  # rims an edge apart: nothing to weld
    assert weld_close_vertices(holed) is holed
    # a strip whose two long sides are far closer than 1% of their edges, joined by its short edges:
    # border vertices that an edge joins stay two, however close
    n = 20
    x = np.arange(n, dtype=float)
    vertices = np.r_[np.c_[x, np.zeros(n), np.zeros(n)], np.c_[x, np.full(n, 1e-4), np.zeros(n)]]
    i = np.arange(n - 1)
    strip = from_arrays(vertices, np.r_[np.c_[i, i + 1, i + n + 1], np.c_[i, i + n + 1, i + n]])
    assert weld_close_vertices(strip) is strip


def test_vertices_that_share_coordinates_but_not_all_three_stay_apart(octopus):
    # the check for coincident vertices sorts by x and compares whole rows only among equal x's
    vertices = octopus.vertices.copy()
    vertices[::2, 0] = np.round(vertices[::2, 0], 1)  # many vertices share an x, none a position
    assert np.unique(vertices[:, 0]).size < vertices.shape[0] // 2
    mesh = from_arrays(vertices, octopus.faces)
    assert merge_coincident_vertices(mesh) is mesh
    # one copy that shares its x with many others is found
    tied = int(np.flatnonzero(vertices[:, 0] == vertices[0, 0])[-1])
    copied = from_arrays(np.r_[vertices, vertices[tied:tied + 1]],
                         np.r_[octopus.faces, [[octopus.n_vertices, 1, 2]]])
    joined = merge_coincident_vertices(copied)
    assert joined.n_vertices == octopus.n_vertices and joined.faces[-1].tolist() == [tied, 1, 2]


# -- orientation ------------------------------------------------------------------------------
def _signed_volume(mesh):
    tri = mesh.triangles
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def _mixed_windings(faces, share, seed):
    """faces with a random ``share`` of rows reversed (c, b, a), as a careless exporter writes them."""
    flip = np.random.default_rng(seed).random(len(faces)) < share
    out = faces.copy()
    out[flip] = faces[flip][:, ::-1]
    return out, flip


@pytest.mark.parametrize("name", ["octopus_125", "chair_114"])
def test_orient_faces_restores_mixed_and_inside_out_windings(name):
    mesh = load_mesh(SAMPLES / f"{name}.off")
    assert _signed_volume(mesh) > 0 and orient_faces(mesh) is mesh  # consistent and outward: untouched
    mixed, flip = _mixed_windings(mesh.faces, 0.3, seed=1)
    for faces in (mixed, mesh.faces[:, ::-1]):
        broken = from_arrays(mesh.vertices, faces)
        fixed = orient_faces(broken)
        np.testing.assert_array_equal(fixed.faces, mesh.faces)
        np.testing.assert_array_equal(fixed.source_face, broken.source_face)
    assert 0.2 < flip.mean() < 0.4


def test_orient_faces_on_open_meshes_and_separate_parts(octopus):
    """Holes (open patches, no volume to go by) and a second part that is inside out on its own."""
    keep = np.ones(octopus.n_faces, dtype=bool)
    keep[np.arange(0, octopus.n_faces, 53)] = False
    holed = octopus.faces[keep]
    second = load_mesh(SAMPLES / "glasses_52.off")
    vertices = np.r_[octopus.vertices, second.vertices + (10, 0, 0)]
    truth = np.r_[holed, second.faces + octopus.n_vertices]
    mixed, _ = _mixed_windings(holed, 0.3, seed=2)
    broken = from_arrays(vertices, np.r_[mixed, second.faces[:, ::-1] + octopus.n_vertices])
    fixed = orient_faces(broken)
    np.testing.assert_array_equal(fixed.faces, truth)
    assert fixed.n_components == broken.n_components


def test_orient_faces_leaves_what_it_cannot_orient():
    """A Moebius strip has no consistent winding: it is returned as it is; a flat sheet has no inside:
    either winding stays."""
    n = 24
    angle = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = []
    for t in angle:
        for s in (-0.3, 0.3):
            r = 1 + s * np.cos(t / 2)
            ring.append((r * np.cos(t), r * np.sin(t), s * np.sin(t / 2)))
    faces = []
    for i in range(n):
        a, b = 2 * i, 2 * i + 1
        c, d = (2 * (i + 1)) % (2 * n), (2 * (i + 1) + 1) % (2 * n)
        if i == n - 1:  # the half twist: the strip's edges swap
            c, d = d, c
        faces += [(a, b, d), (a, d, c)]
    moebius = from_arrays(np.array(ring), np.array(faces))
    assert orient_faces(moebius) is moebius
    twisted, _ = _mixed_windings(moebius.faces, 0.3, seed=3)
    twisted = from_arrays(moebius.vertices, twisted)
    assert orient_faces(twisted) is twisted  # not made "consistent" somewhere else either
    untwisted = np.array(faces)
    untwisted[-2:] = [(2 * n - 2, 2 * n - 1, 1), (2 * n - 2, 1, 0)]  # the same strip closed without the twist
    ring_mixed, _ = _mixed_windings(untwisted, 0.3, seed=3)
    band = orient_faces(from_arrays(np.array(ring), ring_mixed)).faces  # orientable: one winding throughout
    assert (band == untwisted).all() or (band == untwisted[:, ::-1]).all()
    grid = np.array([(x, y, 0.0) for y in range(3) for x in range(3)], dtype=float)
    sheet = np.array([(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (3, 4, 7), (3, 7, 6), (4, 5, 8), (4, 8, 7)])
    for faces in (sheet, sheet[:, ::-1]):
        flat = from_arrays(grid, faces)
        assert orient_faces(flat) is flat
    mixed = sheet.copy()
    mixed[[1, 6]] = sheet[[1, 6]][:, ::-1]
    fixed = orient_faces(from_arrays(grid, mixed))
    np.testing.assert_array_equal(fixed.faces, sheet)  # made consistent with its first triangle


def _orient_faces_before(mesh):
    """`orient_faces` as it was written before it was sped up (a stable sort of the sides by edge; the
    volume from the three corners about the patch centre), kept as the reference its result must equal."""
    import scipy.sparse
    import scipy.sparse.csgraph

    faces, n = mesh.faces, mesh.n_faces
    sides = faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
    side_edge = mesh.face_edges.reshape(-1)
    on_edge = np.bincount(side_edge, minlength=int(side_edge.max()) + 1)
    manifold = on_edge[side_edge] == 2
    order = np.argsort(side_edge[manifold], kind="stable")
    side_ids = np.flatnonzero(manifold)[order].reshape(-1, 2)
    f, g = side_ids[:, 0] // 3, side_ids[:, 1] // 3
    same_direction = sides[side_ids[:, 0], 0] == sides[side_ids[:, 1], 0]
    keep = f != g
    f, g, same_direction = f[keep], g[keep], same_direction[keep]
    n_comp, component = scipy.sparse.csgraph.connected_components(
        scipy.sparse.coo_matrix((np.ones(f.size), (f, g)), shape=(n, n)), directed=False)
    flip = np.zeros(n, dtype=bool)
    orientable = np.ones(n_comp, dtype=bool)
    if same_direction.any():
        a = np.r_[f, f + n]
        b = np.r_[np.where(same_direction, g + n, g), np.where(same_direction, g, g + n)]
        graph = scipy.sparse.coo_matrix((np.ones(a.size), (a, b)), shape=(2 * n, 2 * n))
        _, node_label = scipy.sparse.csgraph.connected_components(graph, directed=False)
        root = np.full(n_comp, n, dtype=np.int64)
        np.minimum.at(root, component, np.arange(n))
        flip = node_label[n:] == node_label[root[component]]
        orientable[component[node_label[:n] == node_label[n:]]] = False
        flip &= orientable[component]
    area = mesh.face_areas
    patch_area = np.bincount(component, area, minlength=n_comp)
    weighted = area[:, None] * mesh.face_centroids
    centre = np.stack([np.bincount(component, weighted[:, k], minlength=n_comp) for k in range(3)], axis=1)
    centre /= np.maximum(patch_area, 1e-300)[:, None]
    rel = mesh.triangles - centre[component][:, None, :]
    signed = np.einsum("ij,ij->i", rel[:, 0], np.cross(rel[:, 1], rel[:, 2])) * np.where(flip, -1.0, 1.0)
    volume = np.bincount(component, signed, minlength=n_comp)
    flip ^= (orientable & (volume < -1e-9 * patch_area ** 1.5))[component]
    out = faces.copy()
    out[flip] = faces[flip][:, ::-1]
    return out


@pytest.mark.parametrize("category", ["Ant", "Cup", "Glasses", "Mech", "Table", "Vase"])
def test_orient_faces_equals_the_method_before_it_on_real_meshes(psb_root, category):
    """The same windings as the sort-based method on PSB shapes broken several ways: mixed windings,
    inside out, holes, a far-moved copy beside an inside-out one, non-manifold edges (a fin of triangles
    on existing edges) and a duplicated triangle."""
    path = sorted((psb_root / category).glob("*.off"), key=lambda f: int(f.stem))[0]
    mesh = load_mesh(path)
    rng = np.random.default_rng(4)
    mixed, _ = _mixed_windings(mesh.faces, 0.4, seed=5)
    holed = mixed[rng.random(mesh.n_faces) > 0.02]
    n_v = mesh.n_vertices
    two = np.r_[mesh.faces, mesh.faces[:, ::-1] + n_v]
    fin = mesh.faces[rng.choice(mesh.n_faces, 40, replace=False)]
    fin = np.c_[fin[:, 0], fin[:, 1], np.full(40, n_v)]  # a third triangle on 40 edges: non-manifold
    cases = {
        "as is": (mesh.vertices, mesh.faces),
        "mixed": (mesh.vertices, mixed),
        "inside out": (mesh.vertices, mesh.faces[:, ::-1]),
        "holed": (mesh.vertices, holed),
        "two parts, far away": (np.r_[mesh.vertices, mesh.vertices + 1e4] + 3e5, two),
        "non-manifold": (np.r_[mesh.vertices, mesh.vertices.mean(axis=0, keepdims=True)], np.r_[mixed, fin]),
        "duplicate": (mesh.vertices, np.r_[mixed, mixed[:1]]),
    }
    changed = 0
    for name, (vertices, faces) in cases.items():
        broken = from_arrays(vertices, faces)
        fixed = orient_faces(broken)
        np.testing.assert_array_equal(fixed.faces, _orient_faces_before(broken), err_msg=f"{path}: {name}")
        changed += fixed is not broken
    assert changed >= 4  # the broken copies were mended, not passed through


def _with_noise(mesh, share_of_diagonal, seed=0):
    diagonal = np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    noise = np.random.default_rng(seed).normal(0, share_of_diagonal * diagonal, mesh.vertices.shape)
    return from_arrays(mesh.vertices + noise, mesh.faces), noise


def _volume(mesh):
    t = mesh.triangles
    return np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6


@pytest.mark.parametrize("name", ["human_9", "chair_114", "airplane_74", "plier_214"])
def test_vertex_noise_is_found_and_smoothed_away(name):
    mesh = load_mesh(SAMPLES / f"{name}.off")
    assert not is_noisy(mesh)
    noisy, noise = _with_noise(mesh, 3e-3)
    assert is_noisy(noisy)
    assert offset_correlation(noisy) < 0 < 0.7 < offset_correlation(mesh)
    smoothed = taubin_smooth(noisy, 10)
    assert np.array_equal(smoothed.faces, mesh.faces) and smoothed.path == noisy.path
    assert not is_noisy(smoothed) and offset_correlation(smoothed) > 0.85
    assert median_normal_angle(smoothed) < 0.5 * median_normal_angle(noisy)
    # back towards the clean surface, and without the shrinking of plain Laplacian smoothing
    back = np.linalg.norm(smoothed.vertices - mesh.vertices, axis=1).mean()
    assert back < 0.8 * np.linalg.norm(noise, axis=1).mean()
    assert abs(_volume(smoothed) / _volume(mesh) - 1) < 0.02


@pytest.mark.parametrize("name", ["chair_114", "airplane_74", "plier_214"])
def test_light_vertex_noise_is_found_and_smoothed_until_neighbours_agree(name):
    """Noise of 0.1% of the diagonal bends these samples' neighbouring triangles by a median 12-14 degrees,
    under the 15 of the first rule, which let it through (and took shapes to another category)."""
    from sfcn_core.prepare import SMOOTHED_CORRELATION, SMOOTHING_MAX_STEPS, denoise

    mesh = load_mesh(SAMPLES / f"{name}.off")
    noisy, noise = _with_noise(mesh, 1e-3)
    assert 8 < median_normal_angle(noisy) < 15 and is_noisy(noisy)
    smoothed, note = denoise(noisy)
    steps = int(note.split(" with ")[1].split()[0])
    assert offset_correlation(smoothed) >= SMOOTHED_CORRELATION or steps == SMOOTHING_MAX_STEPS
    assert not is_noisy(smoothed)
    back = np.linalg.norm(smoothed.vertices - mesh.vertices, axis=1).mean()
    assert back < 0.8 * np.linalg.norm(noise, axis=1).mean()


def test_noise_far_above_the_edge_length_is_found():
    """A dense mesh (human_9 subdivided twice, 84,384 triangles) with noise of 0.6% of the diagonal, several
    times its edges: triangles face every way (median fold over 100 degrees) and neighbouring offsets agree
    again by chance (correlation above 0.1), which the first rule read as clean."""
    import trimesh.remesh

    from sfcn_core.prepare import denoise

    mesh = load_mesh(SAMPLES / "human_9.off")
    vertices, faces = trimesh.remesh.subdivide(*trimesh.remesh.subdivide(mesh.vertices, mesh.faces))
    dense = from_arrays(vertices, faces)
    assert not is_noisy(dense)
    noisy, noise = _with_noise(dense, 6e-3)
    assert offset_correlation(noisy) > 0.1 and median_normal_angle(noisy) > 100
    assert corner_normal_angle(noisy) > 50 > 5 > corner_normal_angle(dense)
    assert is_noisy(noisy)
    smoothed, note = denoise(noisy)
    assert note is not None and median_normal_angle(smoothed) < 15
    back = np.linalg.norm(smoothed.vertices - dense.vertices, axis=1).mean()
    assert back < 0.5 * np.linalg.norm(noise, axis=1).mean()
    # the implicit step after the Taubin steps (a mesh over SMOOTHING_SCALE_FACES) reaches what they do not
    steps = int(note.split(" with ")[1].split()[0])
    assert "implicit step" in note
    taubin_only = taubin_smooth(noisy, steps)
    assert back < 0.8 * np.linalg.norm(taubin_only.vertices - dense.vertices, axis=1).mean()
    assert abs(smoothed.total_area / dense.total_area - 1) < abs(taubin_only.total_area / dense.total_area - 1)


def test_implicit_smooth_arguments_and_lone_vertices(octopus):
    assert implicit_smooth(octopus, 0) is octopus
    with pytest.raises(ValueError, match="time"):
        implicit_smooth(octopus, -1)
    lone = from_arrays(np.r_[octopus.vertices, [[5.0, 5.0, 5.0]]], octopus.faces, path="x.off")
    smoothed = implicit_smooth(lone, 4.0)
    assert np.array_equal(smoothed.faces, lone.faces) and smoothed.path == "x.off"
    np.testing.assert_array_equal(smoothed.vertices[-1], [5.0, 5.0, 5.0])  # on no edge: where it was
    moved = np.linalg.norm(smoothed.vertices[:-1] - octopus.vertices, axis=1)
    assert moved.max() > 0 and np.isfinite(smoothed.vertices).all()
    # one step of time t solves (D + t (D - A)) x = D x0: checked against the sparse system directly
    degree = np.bincount(octopus.edges.reshape(-1), minlength=octopus.n_vertices).astype(float)
    a = np.zeros((octopus.n_vertices,) * 2)
    a[octopus.edges[:, 0], octopus.edges[:, 1]] = a[octopus.edges[:, 1], octopus.edges[:, 0]] = 1
    residual = (np.diag(degree) * 5.0 - 4.0 * a) @ smoothed.vertices[:-1] - degree[:, None] * octopus.vertices
    assert np.abs(residual).max() < 1e-4 * np.abs(degree[:, None] * octopus.vertices).max()


@pytest.mark.parametrize("name", ["Chairs/shapes/0339.obj", "Aliens/shapes/103.obj", "Chairs/shapes/0396.obj"])
def test_the_coseg_meshes_nearest_the_noise_rule_are_not_called_noisy(coseg_root, name):
    """Of the 1,233 development meshes, the one whose neighbouring offsets agree least (a coarse chair,
    correlation -0.07 at a median angle of 5 degrees), the roughest of 1,000 triangles or more (an alien,
    26 degrees) and the one whose triangles face farthest from their corners' normals (a chair, 17 degrees)."""
    mesh = orient_faces(merge_coincident_vertices(load_mesh(coseg_root / name)))
    assert not is_noisy(mesh)
    assert corner_normal_angle(mesh) < 20


@pytest.mark.parametrize("name,faces", [("Bust/309", None), ("Bearing/341", None), ("Bust/302", 1500),
                                        ("Human/6", 800)])
def test_rough_coarse_and_cad_meshes_are_not_called_noisy(psb_root, name, faces):
    """The PSB meshes nearest the rule's thresholds: the roughest (Bust/309, median angle 16 degrees), the
    one whose neighbouring offsets agree least (Bearing/341, a CAD part), and decimated copies whose angles
    reach those of noise (Human/6 at 800 triangles: 27 degrees)."""
    import fast_simplification

    mesh = load_mesh(psb_root / f"{name}.off")
    if faces is not None:
        points, triangles = fast_simplification.simplify(mesh.vertices, mesh.faces,
                                                         target_reduction=1 - faces / mesh.n_faces)
        mesh = from_arrays(points, triangles)
    assert not is_noisy(mesh)


def test_taubin_smooth_arguments(octopus):
    assert taubin_smooth(octopus, 0) is octopus
    with pytest.raises(ValueError, match="steps"):
        taubin_smooth(octopus, -1)
    flat = from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    assert offset_correlation(flat) == 1.0 and median_normal_angle(flat) == 0.0 and not is_noisy(flat)


def test_face_adjacency_geometry(octopus):
    a, b = octopus.face_adjacency.T
    assert np.all(a < b)
    edge = octopus.face_adjacency_edges
    for side in (a, b):
        has = (octopus.faces[side] == edge[:, :1]).any(1) & (octopus.faces[side] == edge[:, 1:]).any(1)
        assert has.all()
    length = np.linalg.norm(octopus.vertices[edge[:, 0]] - octopus.vertices[edge[:, 1]], axis=1)
    np.testing.assert_allclose(octopus.face_adjacency_edge_length, length)
    reference = trimesh.Trimesh(octopus.vertices, octopus.faces, process=False)
    ref_angle = dict(zip(map(tuple, np.sort(reference.face_adjacency, axis=1).tolist()),
                         reference.face_adjacency_angles))
    ours = np.array([ref_angle[tuple(p)] for p in octopus.face_adjacency.tolist()])
    np.testing.assert_allclose(octopus.face_adjacency_angle, ours, atol=1e-7)
    ref_convex = dict(zip(map(tuple, np.sort(reference.face_adjacency, axis=1).tolist()),
                          reference.face_adjacency_convex))
    flat = octopus.face_adjacency_angle < 1e-6
    agree = np.array([ref_convex[tuple(p)] for p in octopus.face_adjacency.tolist()]) == octopus.face_adjacency_convex
    assert agree[~flat].all()


# -- triangle strips (PLY tristrips) ---------------------------------------------------------------
def _vtk_strips(mesh):
    """The triangle strips VTK's stripper makes of a real mesh: a list of vertex id lists."""
    import pyvista

    cells = np.c_[np.full(mesh.n_faces, 3), mesh.faces].ravel()
    flat = pyvista.PolyData(mesh.vertices, cells).strip(join=False).strips
    strips, i = [], 0
    while i < flat.size:
        strips.append(flat[i + 1 : i + 1 + flat[i]].tolist())
        i += flat[i] + 1
    return strips


def _vtk_strip_triangles(vertices, strips):
    """VTK's decomposition of the strips as cells (its PLY reader reads no tristrips), degenerate ones dropped."""
    import pyvista

    cells = np.concatenate([[len(s), *s] for s in strips])
    tri = pyvista.PolyData(np.asarray(vertices, float), strips=cells).triangulate().regular_faces
    return tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]


def _joined(a, b):
    """Strips a and b as one, joined by degenerate triangles the way old exporters wrote them (b keeps its
    winding: its first triangle lands on an even position)."""
    return [*a, a[-1], *([a[-1]] if len(a) % 2 else []), b[0], *b]


@pytest.fixture(scope="module")
def octopus_strips(octopus):
    strips = _vtk_strips(octopus)
    # the first 20 strips as one, joined by degenerate triangles; the rest separated by -1
    joined = strips[0]
    for s in strips[1:20]:
        joined = _joined(joined, s)
    return [joined, *strips[20:]]


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("one_row", [True, False], ids=["one_row", "row_per_strip"])
def test_ply_triangle_strips_of_a_real_mesh(tmp_path, octopus, octopus_strips, fmt, one_row):
    path = write_ply_strips(tmp_path / "strips.ply", octopus.vertices, octopus_strips, fmt, one_row)
    mesh = load_mesh(path)
    # the triangles VTK makes of the same strips, in order and wound alike; together the original surface
    np.testing.assert_array_equal(mesh.faces, _vtk_strip_triangles(octopus.vertices, octopus_strips))
    assert mesh.n_faces == octopus.n_faces
    assert {tuple(f) for f in canonical(mesh.faces)} == {tuple(f) for f in canonical(octopus.faces)}
    np.testing.assert_allclose(mesh.vertices, octopus.vertices, rtol=1e-6)  # float32 in the file
    # each strip is one source face: a strip of n vertices gives n - 2 triangles (the joined one fewer: the
    # degenerate joins are dropped)
    assert mesh.n_source_faces == len(octopus_strips)
    counts = np.bincount(mesh.source_face, minlength=mesh.n_source_faces)
    np.testing.assert_array_equal(counts[1:], [len(s) - 2 for s in octopus_strips[1:]])
    assert counts[0] == sum(len(s) - 2 for s in _vtk_strips(octopus)[:20])
    assert np.all(np.diff(mesh.source_face) >= 0)
    for k in (0, 1, len(octopus_strips) - 1):
        assert set(mesh.faces[mesh.source_face == k].ravel()) <= set(octopus_strips[k])
    assert orient_faces(mesh) is mesh  # one winding throughout, outward: as the octopus itself


def test_ply_triangle_strips_over_a_grid(tmp_path):
    """A 3 x 3 vertex grid (vertex r * 3 + c at x = c, y = r), one strip per row of quads, checked against
    triangles written out by hand: odd triangles swap their first two corners, so all face -z."""
    vertices = np.array([[c, r, 0.0] for r in range(3) for c in range(3)])
    rows = [[0, 3, 1, 4, 2, 5], [3, 6, 4, 7, 5, 8]]
    expected = [[0, 3, 1], [1, 3, 4], [1, 4, 2], [2, 4, 5], [3, 6, 4], [4, 6, 7], [4, 7, 5], [5, 7, 8]]
    for fmt in ("ascii", "binary_little_endian"):
        mesh = load_mesh(write_ply_strips(tmp_path / f"grid_{fmt}.ply", vertices, rows, fmt))
        np.testing.assert_array_equal(mesh.faces, expected)
        np.testing.assert_array_equal(mesh.source_face, [0, 0, 0, 0, 1, 1, 1, 1])
        assert mesh.n_source_faces == 2
        np.testing.assert_allclose(mesh.face_normals, np.tile([0.0, 0.0, -1.0], (8, 1)))
        # the same rows joined into one strip by degenerate triangles (5, 5, 3, 3): one source face
        joined = load_mesh(write_ply_strips(tmp_path / f"joined_{fmt}.ply", vertices, [_joined(*rows)], fmt))
        np.testing.assert_array_equal(joined.faces, expected)
        assert joined.n_source_faces == 1 and not joined.source_face.any()
    # a face element and a strip element in one file: the faces first, then the strips' triangles
    text = write_ply_strips(tmp_path / "both.ply", vertices, rows[1:]).read_text()
    text = text.replace("end_header", "element face 1\nproperty list uchar int vertex_indices\nend_header")
    (tmp_path / "both.ply").write_text(text + "4 0 3 4 1\n")
    both = load_mesh(tmp_path / "both.ply")
    np.testing.assert_array_equal(both.faces, [[0, 3, 4], [0, 4, 1], *expected[4:]])
    np.testing.assert_array_equal(both.source_face, [0, 0, 1, 1, 1, 1])
    assert both.n_source_faces == 2


def test_labelled_ply_of_a_strip_mesh_round_trips(tmp_path, octopus, octopus_strips):
    """Strips are not fans: the labelled PLY of a strip mesh holds its triangles, each with its own label,
    and pyvista reads them; a .seg has one label per strip (the file's faces)."""
    import pyvista

    from sfcn_core.labels import label_colours, read_labels, write_labelled_ply, write_seg

    path = write_ply_strips(tmp_path / "strips.ply", octopus.vertices, octopus_strips, "binary_little_endian")
    mesh = load_mesh(path)
    truth = read_labels(SAMPLES / "octopus_125_labels.txt", octopus)
    index = {tuple(f): t for t, f in enumerate(canonical(octopus.faces).tolist())}
    labels = truth.labels[[index[tuple(f)] for f in canonical(mesh.faces).tolist()]]
    assert np.unique(labels).size == truth.n_labels  # the strips cross parts: labels change within strips
    out = tmp_path / "labelled.ply"
    write_labelled_ply(out, mesh, labels, truth.names)
    back = load_mesh(out)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    again = read_labels(out, back)
    np.testing.assert_array_equal(again.labels, labels)
    assert again.names == truth.names
    reference = pyvista.read(str(out))
    np.testing.assert_array_equal(reference.regular_faces, mesh.faces)
    np.testing.assert_array_equal(reference.cell_data["RGB"], label_colours(labels))  # VTK sees the colours
    write_seg(tmp_path / "strips.seg", mesh, labels)
    per_strip = np.loadtxt(tmp_path / "strips.seg", dtype=np.int64)
    assert per_strip.shape == (len(octopus_strips),)
    np.testing.assert_array_equal(per_strip, labels[np.searchsorted(mesh.source_face, np.arange(len(octopus_strips)))])
    np.testing.assert_array_equal(read_labels(tmp_path / "strips.seg", mesh).labels, per_strip[mesh.source_face])


# -- other formats through trimesh -----------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".stl", ".glb", ".gltf"])
def test_stl_and_gltf_vertices_are_merged(tmp_path, octopus, suffix):
    ref = trimesh.Trimesh(octopus.vertices, octopus.faces, process=False)
    path = tmp_path / f"o{suffix}"
    if suffix == ".gltf":
        ref.export(str(path))  # writes the .gltf with its buffer embedded
    else:
        path.write_bytes(ref.export(file_type=suffix[1:]))
    mesh = load_mesh(path)
    assert mesh.n_faces == octopus.n_faces
    assert mesh.n_vertices == len(np.unique(octopus.faces))
    assert mesh.n_components == 1
    assert mesh.face_adjacency.shape[0] == octopus.face_adjacency.shape[0]
    np.testing.assert_allclose(mesh.face_centroids, octopus.face_centroids, atol=1e-5)


# -- bad input ------------------------------------------------------------------------------------
def _bad(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


BAD_FILES = [
    ("empty.off", b"", "empty"),
    ("blank.off", "# only a comment\n\n", "no data"),
    ("text.off", "hello world\n", "not an OFF"),
    ("nofaces.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "no faces"),
    ("short.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "ends early"),
    ("nan.off", "OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n", "NaN"),
    ("inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
    ("range.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", "out of range"),
    ("negative.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n", "out of range"),
    ("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "out of range"),
    ("word.off", "OFF\n3 1 0\n0 0 0\n1 zero 0\n0 1 0\n3 0 1 2\n", "not a number"),
    ("fraction.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n", "not an integer"),
    ("negsize.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n-1 0 1 2\n", "announces -1 corners"),
    ("longface.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2\n", "its line has fewer"),
    ("twocorner.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", "at least 3"),
    ("binary.off", "OFF BINARY\n", "binary OFF"),
    ("points.obj", "v 0 0 0\nv 1 0 0\n", "no faces"),
    ("noheader.ply", "element vertex 3\n", "not a PLY"),
    ("points.ply",
     "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     "end_header\n0 0 0\n", "no faces"),
    ("format.ply", "ply\nformat wavelet 1.0\nend_header\n", "format"),
    ("shortbin.ply",
     b"ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n\x00\x00", "ends early"),
    ("range.ply",
     "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
     "0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n", "out of range"),
    ("range_strip.ply",
     "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     "element tristrips 1\nproperty list int int vertex_indices\nend_header\n"
     "0 0 0\n1 0 0\n0 1 0\n8 0 1 2 -1 0 1 2 3\n", "triangle strip 1 refers to a vertex out of range"),
    ("minus_two_strip.ply",
     "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     "element tristrips 1\nproperty list int int vertex_indices\nend_header\n"
     "0 0 0\n1 0 0\n0 1 0\n4 0 1 -2 2\n", "triangle strip 0 refers to a vertex out of range"),
    ("fraction_strip.ply",
     "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     "element tristrips 1\nproperty list int float vertex_indices\nend_header\n"
     "0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n", "not an integer"),
    ("empty_strips.ply",
     "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     "element tristrips 1\nproperty list int int vertex_indices\nend_header\n"
     "0 0 0\n1 0 0\n0 1 0\n7 0 1 -1 2 -1 1 1\n", "strips hold no triangle"),
    ("garbage.stl", b"\x00\x01garbage" * 5, "no faces"),
    ("garbage.glb", b"glTF\x02\x00\x00\x00" + b"\xff" * 30, "cannot read"),
    ("mesh.xyz", "1 2 3\n", "unsupported format"),
]


@pytest.mark.parametrize("name,content,problem", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_files_raise_mesh_error_naming_file_and_problem(tmp_path, name, content, problem):
    path = _bad(tmp_path, name, content)
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    assert str(err.value).startswith(str(path))
    assert problem.lower() in str(err.value).lower()


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        load_mesh(tmp_path / "absent.off")
    with pytest.raises(MeshError, match="folder"):
        load_mesh(tmp_path)


def test_from_arrays_validates(tmp_path):
    with pytest.raises(MeshError, match="no faces"):
        from_arrays(np.zeros((3, 3)), np.zeros((0, 3), int))
    with pytest.raises(MeshError, match=r"\(V, 3\)"):
        from_arrays(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(MeshError, match="out of range"):
        from_arrays(np.zeros((3, 3)), [[0, 1, 3]])
    mesh = from_arrays(np.eye(3), [[0, 1, 2]])
    assert mesh.n_faces == 1 and np.isclose(mesh.face_areas[0], np.sqrt(3) / 2)
    two = from_arrays(np.eye(4)[:, :3], [[0, 1, 2], [0, 2, 3]], source_face=[0, 0])
    assert two.n_source_faces == 1 and two.to_source_faces(np.array([5, 6])).tolist() == [5]
    with pytest.raises(ValueError, match=r"\(2,\)"):
        from_arrays(np.eye(4)[:, :3], [[0, 1, 2], [0, 2, 3]], source_face=[0])
    with pytest.raises(ValueError, match="in \\[0, 1\\)"):
        from_arrays(np.eye(4)[:, :3], [[0, 1, 2], [0, 2, 3]], source_face=[0, 1], n_source_faces=1)


def test_from_polygons_fans_and_validates():
    square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]])
    mesh = from_polygons(square, [0, 1, 2, 3, 1, 4, 2], [4, 3], path="two.off")
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    np.testing.assert_array_equal(mesh.source_face, [0, 0, 1])
    assert mesh.n_source_faces == 2 and mesh.path == "two.off"
    with pytest.raises(MeshError, match="^two.off: face 1 has 2 corners"):
        from_polygons(square, [0, 1, 2, 3, 1, 4], [4, 2], path="two.off")
    with pytest.raises(MeshError, match="^two.off: face 1 refers to a vertex out of range"):
        from_polygons(square, [0, 1, 2, 3, 1, 5, 2], [4, 3], path="two.off")
    with pytest.raises(MeshError, match="^<arrays>: face corners are not integers"):
        from_polygons(square, [0.0, 1.0, 2.0], [3])
    with pytest.raises(MeshError, match="no faces"):
        from_polygons(square, [], np.zeros(0, int))
    with pytest.raises(ValueError, match="sum to the 4 corners"):
        from_polygons(square, [0, 1, 2, 3], [3])


def test_mesh_error_is_the_one_user_error():
    """`sfcn` and the viewer catch `SFCNError`; callers that caught `ValueError` still do."""
    assert issubclass(MeshError, SFCNError) and issubclass(MeshError, ValueError)
    with pytest.raises(SFCNError, match="no such file"):
        load_mesh("absent.off")


# -- fuzzing: any bytes give a mesh or a MeshError -------------------------------------------------
def _small_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz_sources")
    mesh = load_mesh(SAMPLES / "octopus_125.off")
    faces = mesh.faces[:300]
    used, inverse = np.unique(faces, return_inverse=True)
    vertices, faces = mesh.vertices[used], inverse.reshape(-1, 3)
    polygons, _ = merge_into_quads(from_arrays(vertices, faces))
    files = {
        ".off": write_off(folder / "a.off", vertices, polygons).read_bytes(),
        ".ply": write_ply_binary(folder / "a.ply", vertices, polygons).read_bytes(),
        ".obj": write_obj(folder / "a.obj", vertices, polygons, "slashes").read_bytes(),
        ".stl": trimesh.Trimesh(vertices, faces, process=False).export(file_type="stl"),
    }
    files[".ply.ascii"] = write_ply_ascii(folder / "b.ply", vertices, polygons).read_bytes()
    return files


@pytest.fixture(scope="module")
def fuzz_sources(tmp_path_factory):
    return _small_files(tmp_path_factory)


def _load_or_mesh_error(path):
    try:
        mesh = load_mesh(path)
    except MeshError as exc:
        assert str(exc).startswith(str(path))
        return None
    assert mesh.n_faces > 0 and mesh.faces.min() >= 0 and mesh.faces.max() < mesh.n_vertices
    assert np.all(np.isfinite(mesh.vertices))
    assert mesh.source_face.shape == (mesh.n_faces,) and mesh.source_face.max() < mesh.n_source_faces
    return mesh


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=600), suffix=st.sampled_from([".off", ".ply", ".obj", ".stl", ".glb"]))
def test_random_bytes_give_mesh_or_mesh_error(tmp_path, data, suffix):
    path = tmp_path / f"random{suffix}"
    path.write_bytes(data)
    _load_or_mesh_error(path)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from([".off", ".ply", ".obj", ".stl", ".ply.ascii"]), cut=st.floats(0, 1),
       flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=4))
def test_truncated_and_corrupted_real_files_give_mesh_or_mesh_error(tmp_path, fuzz_sources, kind, cut, flips):
    data = bytearray(fuzz_sources[kind])
    for where, value in flips:
        data[int(where * (len(data) - 1))] = value
    data = bytes(data[: int(cut * len(data))])
    path = tmp_path / f"broken{kind.split('.ascii')[0]}"
    path.write_bytes(data)
    _load_or_mesh_error(path)


@pytest.fixture(scope="module")
def strip_sources(octopus, octopus_strips, tmp_path_factory):
    folder = tmp_path_factory.mktemp("strip_sources")
    strips = octopus_strips[20:60]  # a small file: 40 strips over the octopus's vertices
    return {fmt: write_ply_strips(folder / f"{fmt}.ply", octopus.vertices, strips, fmt, one_row).read_bytes()
            for fmt, one_row in (("ascii", True), ("binary_little_endian", True), ("binary_big_endian", False))}


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"]),
       cut=st.one_of(st.just(1.0), st.floats(0.5, 1)),
       flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=4))
def test_truncated_and_corrupted_strip_files_give_mesh_or_mesh_error(tmp_path, strip_sources, kind, cut, flips):
    data = bytearray(strip_sources[kind])
    for where, value in flips:
        data[int(where * (len(data) - 1))] = value
    path = tmp_path / "broken.ply"
    path.write_bytes(bytes(data[: int(cut * len(data))]))
    _load_or_mesh_error(path)


SUSPICIOUS_TOKENS = [b"-1", b"0", b"1e300", b"nan", b"inf", b"999999999999", b"abc", b"", b"3.5", b"-5", b"4", b"2",
                     b"\n", b"#", b"/", b"f", b"v", b"OFF", b"end_header", b"element face 3", b"1/2/3",
                     b"property list uchar int vertex_indices", b"property float x"]


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from([".off", ".obj", ".ply.ascii"]),
       edits=st.lists(st.tuples(st.floats(0, 1), st.sampled_from(SUSPICIOUS_TOKENS)), min_size=1, max_size=4))
def test_real_files_with_replaced_tokens_give_mesh_or_mesh_error(tmp_path, fuzz_sources, kind, edits):
    import re

    tokens = re.split(rb"(\s+)", fuzz_sources[kind])
    for where, token in edits:
        tokens[int(where * (len(tokens) - 1))] = token
    path = tmp_path / f"edited{kind.split('.ascii')[0]}"
    path.write_bytes(b"".join(tokens))
    _load_or_mesh_error(path)


def test_a_fan_of_thousands_of_triangles_on_one_edge_is_chained_not_paired():
    """A broken file with 30,000 triangles on one edge (and as many collapsed onto a vertex): all pairs would
    be 450M; a chain links the fan, and a side whose corners are one vertex links nothing."""
    from sfcn_core.mesh import MAX_EDGE_FAN

    n = 30_000
    vertices = np.r_[[[0.0, 0, 0], [1.0, 0, 0]], np.c_[np.zeros(n), np.linspace(1, 2, n), np.ones(n)]]
    fan = np.c_[np.zeros(n, int), np.ones(n, int), np.arange(2, n + 2)]
    collapsed = np.c_[np.zeros(n, int), np.zeros(n, int), np.arange(2, n + 2)]
    mesh = from_arrays(vertices, np.r_[fan, collapsed])
    pairs = mesh.face_adjacency
    fan_pairs = pairs[(pairs[:, 0] < n) & (pairs[:, 1] < n)]
    np.testing.assert_array_equal(fan_pairs, np.c_[np.arange(n - 1), np.arange(1, n)])  # the chain, in face order
    cross = pairs[(pairs[:, 0] < n) & (pairs[:, 1] >= n)]
    np.testing.assert_array_equal(cross, np.c_[np.arange(n), np.arange(n) + n])  # each collapsed face: edge (0, k)
    assert len(pairs) == (n - 1) + n
    # a small non-manifold fan still links every pair
    small = MAX_EDGE_FAN
    few = from_arrays(vertices[: small + 2], fan[:small])
    assert len(few.face_adjacency) == small * (small - 1) // 2


def test_edges_and_merging_match_row_wise_unique(octopus):
    """The 1-D keyed edge table and the sort-based vertex merge give what a row-wise np.unique gives."""
    mesh = octopus
    sides = np.sort(mesh.faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    edges, side_edge = np.unique(sides, axis=0, return_inverse=True)
    assert np.array_equal(mesh.edges, edges) and np.array_equal(mesh.face_edges.reshape(-1), side_edge.reshape(-1))
    assert np.array_equal(mesh.used_vertices, np.unique(mesh.faces))
    # split every vertex of the first 500 triangles (a seam), with -0.0 where a coordinate is 0
    rng = np.random.default_rng(1)
    vertices = np.r_[mesh.vertices, mesh.vertices[mesh.faces[:500]].reshape(-1, 3)]
    vertices[rng.integers(0, len(vertices), 20), 0] = 0.0
    copies = vertices[mesh.n_vertices:]
    copies[copies == 0.0] = -0.0
    faces = mesh.faces.copy()
    faces[:500] = mesh.n_vertices + np.arange(1500).reshape(-1, 3)
    split = from_arrays(vertices, faces)
    joined = merge_coincident_vertices(split)
    positions = vertices[np.unique(faces)]
    _, first = np.unique(positions, axis=0, return_index=True)
    assert joined.n_vertices == first.size
    assert np.array_equal(joined.vertices, positions[np.sort(first)])  # the kept ones, in file order
    assert np.array_equal(joined.triangles, split.triangles)  # every triangle where it was


def test_with_vertices_shares_the_connectivity_caches(octopus):
    mesh = from_arrays(octopus.vertices, octopus.faces)
    _ = mesh.face_edges, mesh.used_vertices
    moved = mesh.with_vertices(mesh.vertices * 2.0 + 1.0)
    assert moved.__dict__["_unique_edges"] is mesh.__dict__["_unique_edges"]
    fresh = from_arrays(moved.vertices, moved.faces)
    assert np.array_equal(moved.face_edges, fresh.face_edges) and np.array_equal(moved.edges, fresh.edges)
    assert np.allclose(moved.face_areas, 4.0 * mesh.face_areas)  # geometry is its own
    assert np.allclose(moved.face_adjacency_angle, fresh.face_adjacency_angle)
    with pytest.raises(ValueError):
        mesh.with_vertices(mesh.vertices[:-1])


@pytest.mark.parametrize("name", ["human_9.off", "plier_214.off"])
def test_face_geometry_matches_trimesh(name):
    """The corner cross products, areas, unit normals and centroids against trimesh's own, on real meshes."""
    mesh = load_mesh(SAMPLES / name)
    reference = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    triangles = mesh.vertices[mesh.faces]
    np.testing.assert_array_equal(mesh.triangles_cross,
                                  np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]))
    np.testing.assert_allclose(mesh.face_areas, reference.area_faces, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(mesh.face_normals, reference.face_normals, atol=1e-9)
    np.testing.assert_allclose(mesh.face_centroids, reference.triangles_center, rtol=1e-12, atol=1e-12)


def test_stable_order_is_the_stable_argsort_packed_or_not():
    """Many ties (keys from a small range) and keys as wide as an edge key of a big mesh: the packed sort's
    order is the stable argsort's, position for position; keys too wide to pack take the argsort itself."""
    from sfcn_core.mesh import stable_order

    rng = np.random.default_rng(5)
    for bound, n in ((7, 10_000), (2 ** 40, 3_000_000), (2 ** 62, 1_000)):
        keys = rng.integers(0, bound, n, dtype=np.int64)
        np.testing.assert_array_equal(stable_order(keys, bound), np.argsort(keys, kind="stable"))
    assert stable_order(np.zeros(0, dtype=np.int64), 1).size == 0
    np.testing.assert_array_equal(stable_order(np.array([3]), 4), [0])


def test_running_count_is_the_cumulative_sum_of_a_mask():
    from sfcn_core.mesh import running_count

    rng = np.random.default_rng(3)
    for mask in (rng.random(100_003) < 0.3, np.ones(7, bool), np.zeros(5, bool), np.zeros(0, bool)):
        counted = running_count(mask)
        assert counted.dtype == np.int64 and counted.shape == mask.shape
        np.testing.assert_array_equal(counted, np.cumsum(mask))
