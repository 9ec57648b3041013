"""sfcn_core.labels: PSB, .seg and labelled PLY on real files; PLY written here read back by trimesh and
VTK (pyvista); mismatches and broken files give LabelError; interrupted exports leave old files intact."""
from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest
import pyvista
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_mesh import merge_into_quads, write_off  # the test-file writers of test_mesh.py

from sfcn_core import labels as labels_module
from sfcn_core.labels import (
    LabelError,
    Labels,
    adjacent_label_names,
    border_band,
    find_labels_beside,
    label_colours,
    palette,
    read_label_names,
    read_labels,
    seg_folder_base,
    write_labelled_ply,
    write_seg,
)
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")


@pytest.fixture(scope="module")
def human():
    mesh = load_mesh(SAMPLES / "human_9.off")
    return mesh, read_labels(SAMPLES / "human_9_labels.txt", mesh)


@pytest.fixture(scope="module")
def quad_human(human, tmp_path_factory):
    """human_9 with same-label triangle pairs merged into quads, as an OFF file, and its per-quad labels."""
    mesh, lab = human
    polygons, members = merge_into_quads(mesh, same_label=lab.labels)
    path = write_off(tmp_path_factory.mktemp("quads") / "human_quads.off", mesh.vertices, polygons)
    per_polygon = np.array([lab.labels[m[0]] for m in members])
    return load_mesh(path), polygons, members, per_polygon


# -- the development set ---------------------------------------------------------------------------
def test_every_psb_mesh_and_its_labels_load(psb_root):
    paths = sorted(psb_root.glob("*/*.off"))
    assert len(paths) == 304
    names_by_category: dict[str, set] = {}
    human_seg = psb_root.parent / "psb_human_seg"
    for path in paths:
        mesh = load_mesh(path)
        head = path.read_text(errors="replace").split(None, 3)
        assert mesh.n_faces == mesh.n_source_faces == int(head[2]), path
        lab = read_labels(path.with_name(f"{path.stem}_labels.txt"), mesh)
        assert lab.labels.shape == (mesh.n_faces,)
        assert lab.labels.min() >= 0, f"{path}: a face has no label"
        assert set(np.unique(lab.labels)) == set(range(len(lab.names)))
        names_by_category.setdefault(path.parent.name, set()).update(lab.names)
        seg = read_labels(human_seg / f"{path.stem}.seg", mesh)
        assert seg.labels.min() >= 0 and len(seg.names) == seg.labels.max() + 1
    assert len(names_by_category) == 19
    assert all(2 <= len(names) <= 11 for names in names_by_category.values())
    assert names_by_category["Human"] == {"head", "torso", "upperarm", "lowerarm", "hand", "upperleg", "lowerleg",
                                          "foot"}


def test_psb_labels_match_the_file(human):
    mesh, lab = human
    lines = [line.split() for line in (SAMPLES / "human_9_labels.txt").read_text().splitlines() if line.strip()]
    for name, indices in zip(lines[0::2], lines[1::2]):
        faces = np.array(indices, dtype=int) - 1
        assert np.all(lab.labels[faces] == lab.names.index(name[0]))


def test_adjacent_label_names_are_the_pairs_that_share_an_edge(human):
    mesh, lab = human
    met = adjacent_label_names(mesh, lab)
    # the same, one shared edge at a time: faces that share a vertex pair
    edges = {}
    for f, tri in enumerate(mesh.faces.tolist()):
        for e in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            edges.setdefault(tuple(sorted(e)), []).append(f)
    expected = {tuple(sorted((lab.names[lab.labels[a]], lab.names[lab.labels[b]])))
                for faces in edges.values() for a in faces for b in faces if lab.labels[a] != lab.labels[b]}
    assert met == expected
    assert ("head", "torso") in met and ("foot", "head") not in met  # a human's head meets its torso only
    unlabelled = type(lab)(labels=np.where(lab.labels == lab.names.index("head"), -1, lab.labels), names=lab.names)
    assert not any("head" in pair for pair in adjacent_label_names(mesh, unlabelled))


# -- labelled PLY ------------------------------------------------------------------------------------
def _nearest_centroid_distance(mesh, faces, to):
    """(len(faces),) straight-line distance from each face's centroid to the nearest centroid of ``to``."""
    from scipy.spatial import cKDTree

    return cKDTree(mesh.face_centroids[to]).query(mesh.face_centroids[faces])[0]


def test_border_band_is_the_faces_near_a_boundary(human):
    mesh, labels = human
    per_face = labels.labels
    a, b = mesh.face_adjacency.T
    across = per_face[a] != per_face[b]
    on_boundary = np.zeros(mesh.n_faces, bool)
    on_boundary[a[across]] = on_boundary[b[across]] = True
    assert np.array_equal(border_band(mesh, labels, 0.0), on_boundary)
    unit = np.sqrt(mesh.total_area)
    narrow, wide = border_band(mesh, labels, 0.02), border_band(mesh, labels, 0.05)
    assert on_boundary.sum() < narrow.sum() < wide.sum() < mesh.n_faces
    assert not (narrow & ~wide).any()
    # a walk over the surface is never shorter than the straight line to the nearest boundary face
    far = _nearest_centroid_distance(mesh, np.flatnonzero(wide), np.flatnonzero(on_boundary))
    assert far.max() <= 0.05 * unit
    # and the neighbours of a band face across an edge shorter than what is left of the width are in it
    gap = np.linalg.norm(mesh.face_centroids[a] - mesh.face_centroids[b], axis=1)
    assert not (narrow[a] & ~wide[b] & (gap < 0.03 * unit)).any()
    assert border_band(mesh, labels, 10.0).all()


def test_border_band_widens_one_pair_and_ignores_unlabelled_faces(human):
    mesh, labels = human
    names = labels.names
    per_face = labels.labels
    base = border_band(mesh, labels, 0.01)
    hip = border_band(mesh, labels, 0.01, {("upperleg", "torso"): 0.06})
    added = np.flatnonzero(hip & ~base)
    assert added.size > 0 and not (base & ~hip).any()
    a, b = mesh.face_adjacency.T
    t, u = names.index("torso"), names.index("upperleg")
    pair = ((per_face[a] == t) & (per_face[b] == u)) | ((per_face[a] == u) & (per_face[b] == t))
    hip_border = np.unique(np.r_[a[pair], b[pair]])
    assert _nearest_centroid_distance(mesh, added, hip_border).max() <= 0.06 * np.sqrt(mesh.total_area)
    # a pair the shape does not have widens nothing
    assert np.array_equal(border_band(mesh, labels, 0.01, {("torso", "wing"): 0.5}), base)
    # the head made unlabelled: its boundary with the torso is gone, and so is the band there
    head = names.index("head")
    no_head = Labels(np.where(per_face == head, -1, per_face), names)
    neck = np.flatnonzero(border_band(mesh, labels, 0.0) & (per_face == head))
    assert neck.size and not border_band(mesh, no_head, 0.0)[neck].any()
    with pytest.raises(LabelError, match=">= 0"):
        border_band(mesh, labels, -0.1)


def test_mask_label_borders_script_writes_plys_with_the_band_unlabelled(human, tmp_path):
    import runpy

    mesh, labels = human
    source = tmp_path / "src" / "Human"
    source.mkdir(parents=True)
    for suffix in (".off", "_labels.txt"):
        (source / f"human_9{suffix}").write_bytes((SAMPLES / f"human_9{suffix}").read_bytes())
    script = runpy.run_path(str(Path(__file__).parents[1] / "scripts" / "mask_label_borders.py"))
    out = tmp_path / "out"
    assert script["main"]([str(tmp_path / "src"), str(out), "--width", "0.02",
                           "--pair", "torso", "upperleg", "0.05"]) == 0
    written = load_mesh(out / "Human" / "human_9.ply")
    read = read_labels(out / "Human" / "human_9.ply", written)
    band = border_band(mesh, labels, 0.02, {("torso", "upperleg"): 0.05})
    assert read.names == labels.names
    assert np.array_equal(read.labels, np.where(band, -1, labels.labels))
    assert np.allclose(written.vertices, mesh.vertices, atol=1e-6)
    # an existing file is left alone without --overwrite
    before = (out / "Human" / "human_9.ply").read_bytes()
    script["main"]([str(tmp_path / "src"), str(out), "--width", "0.0"])
    assert (out / "Human" / "human_9.ply").read_bytes() == before


def test_labelled_ply_reads_back_in_trimesh_and_pyvista(human, tmp_path):
    mesh, lab = human
    path = tmp_path / "human.ply"
    write_labelled_ply(path, mesh, lab.labels, lab.names)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    header = path.read_bytes().split(b"end_header")[0].decode()
    for k, name in enumerate(lab.names):
        assert f"comment label {k} {name}\n" in header

    tm = trimesh.load(str(path), process=False)
    np.testing.assert_array_equal(tm.faces, mesh.faces)
    np.testing.assert_allclose(tm.vertices, mesh.vertices, rtol=1e-6, atol=1e-6)
    raw = tm.metadata["_ply_raw"]["face"]["data"]
    np.testing.assert_array_equal(raw["label"], lab.labels)
    assert raw["label"].dtype == np.int32

    grid = pyvista.read(str(path))
    assert grid.n_cells == mesh.n_faces
    colours = np.asarray(grid.cell_data["RGB"])
    assert colours.dtype == np.uint8
    np.testing.assert_array_equal(colours, palette(len(lab.names))[lab.labels])

    again = read_labels(path, load_mesh(path))
    np.testing.assert_array_equal(again.labels, lab.labels)
    assert again.names == lab.names


def test_quad_mesh_labels_and_ply_keep_the_files_faces(quad_human, human, tmp_path):
    quads, polygons, members, per_polygon = quad_human
    mesh, lab = human
    assert quads.n_source_faces == len(polygons) < mesh.n_faces == quads.n_faces
    seg = tmp_path / "human_quads.seg"
    seg.write_text("\n".join(map(str, per_polygon)) + "\n")
    read = read_labels(seg, quads)
    assert read.labels.shape == (quads.n_faces,)
    np.testing.assert_array_equal(read.labels, lab.labels[np.concatenate(members)])

    path = tmp_path / "quads.ply"
    write_labelled_ply(path, quads, read.labels, lab.names)
    grid = pyvista.read(str(path))
    assert [list(p) for p in grid.irregular_faces] == polygons  # the file's quads, in the file's order
    np.testing.assert_array_equal(np.asarray(grid.cell_data["RGB"]), label_colours(per_polygon))
    back = load_mesh(path)
    assert back.n_source_faces == len(polygons)
    np.testing.assert_array_equal(back.faces, quads.faces)
    np.testing.assert_array_equal(read_labels(path, back).labels, read.labels)
    np.testing.assert_array_equal(read_labels(path, quads).labels, read.labels)


def quadrangulate(mesh):
    """Split every triangle into three quads (corner, edge midpoint, centroid, edge midpoint): an all-quad
    mesh with shared midpoints. Returns vertices, quads (3F, 4), parent triangle of each quad (3F,)."""
    sides = np.sort(mesh.faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    edges, side_edge = np.unique(sides, axis=0, return_inverse=True)
    side_edge = side_edge.reshape(-1, 3)  # side k of a face goes from corner k to corner k+1
    mid = mesh.n_vertices + side_edge
    centre = mesh.n_vertices + len(edges) + np.arange(mesh.n_faces)
    vertices = np.r_[mesh.vertices, mesh.vertices[edges].mean(axis=1), mesh.face_centroids]
    quads = np.concatenate([np.stack([mesh.faces[:, k], mid[:, k], centre, mid[:, (k + 2) % 3]], axis=1)
                            for k in range(3)])
    return vertices, quads, np.tile(np.arange(mesh.n_faces), 3)


def test_all_quad_ply_reads_back_in_trimesh_and_pyvista(human, tmp_path):
    mesh, lab = human
    vertices, quads, parent = quadrangulate(mesh)
    quad_mesh = load_mesh(write_off(tmp_path / "allquads.off", vertices, quads.tolist()))
    assert quad_mesh.n_source_faces == len(quads) and quad_mesh.n_faces == 2 * len(quads)
    assert np.isclose(quad_mesh.total_area, mesh.total_area, rtol=1e-9)
    per_quad = lab.labels[parent]
    path = tmp_path / "allquads.ply"
    write_labelled_ply(path, quad_mesh, quad_mesh.from_source_faces(per_quad), lab.names)
    raw = trimesh.load(str(path), process=False).metadata["_ply_raw"]["face"]["data"]
    np.testing.assert_array_equal(raw["label"], per_quad)
    np.testing.assert_array_equal(raw["vertex_indices"]["f1"], quads)
    grid = pyvista.read(str(path))
    np.testing.assert_array_equal(grid.regular_faces, quads)
    np.testing.assert_array_equal(np.asarray(grid.cell_data["RGB"]), palette(len(lab.names))[per_quad])


def test_unlabelled_faces_are_grey_and_minus_one(human, tmp_path):
    mesh, lab = human
    partial = lab.labels.copy()
    partial[::3] = -1
    path = tmp_path / "partial.ply"
    write_labelled_ply(path, mesh, partial, lab.names)
    np.testing.assert_array_equal(read_labels(path, mesh).labels, partial)
    rgb = np.asarray(pyvista.read(str(path)).cell_data["RGB"])
    np.testing.assert_array_equal(rgb[::3], np.tile(labels_module.UNLABELLED_COLOUR, (len(rgb[::3]), 1)))


def test_write_rejects_wrong_shapes(human, tmp_path):
    mesh, lab = human
    with pytest.raises(ValueError, match=rf"\({mesh.n_faces},\)"):
        write_labelled_ply(tmp_path / "x.ply", mesh, lab.labels[:-1], lab.names)
    with pytest.raises(ValueError, match="integers"):
        write_seg(tmp_path / "x.seg", mesh, lab.labels.astype(float))
    assert not list(tmp_path.iterdir())


# -- .seg ----------------------------------------------------------------------------------------------
def test_seg_round_trip_and_base_rule(human, tmp_path):
    mesh, lab = human
    path = tmp_path / "h.seg"
    write_seg(path, mesh, lab.labels)
    assert path.read_text().split() == [str(v) for v in lab.labels]
    np.testing.assert_array_equal(read_labels(path, mesh).labels, lab.labels)
    one_based = tmp_path / "coseg.seg"
    one_based.write_text("\n".join(str(v + 1) for v in lab.labels))
    read = read_labels(one_based, mesh)
    np.testing.assert_array_equal(read.labels, lab.labels)
    assert read.names == [f"segment_{k}" for k in range(len(lab.names))]


def test_coseg_seg_base_is_decided_for_the_gt_folder(coseg_root, tmp_path):
    """A COSEG vase without part 1 (its smallest id is 2) reads with the names of its folder's other files:
    the per-file rule alone would call it 0-based and name its parts one segment too high."""
    gt = coseg_root / "Vases" / "gt"
    ids = {path: np.loadtxt(path, dtype=np.int64) for path in sorted(gt.glob("*.seg"))}
    assert min(v.min() for v in ids.values()) == 1  # COSEG is 1-based: no file has a 0
    without_1 = [path for path, v in ids.items() if not np.any(v == 1)]
    assert len(without_1) == 57 and seg_folder_base(gt) == 1
    path = without_1[0]
    mesh = load_mesh(coseg_root / "Vases" / "shapes" / f"{path.stem}.obj")
    read = read_labels(path, mesh)
    np.testing.assert_array_equal(read.labels, ids[path] - 1)  # 1-based id k is segment_<k-1>
    assert read.names == [f"segment_{k}" for k in range(ids[path].max())]
    assert "1-based" in read.seg_rule and str(gt) in read.seg_rule
    with_1 = next(p for p, v in ids.items() if np.any(v == 1) and v.max() == ids[path].max())
    assert read_label_names(with_1) == read_label_names(path) == read.names
    # the same file alone (not in a gt/ folder) keeps the per-file rule, which reads it as 0-based
    lone = tmp_path / path.name
    lone.write_bytes(path.read_bytes())
    alone = read_labels(lone, mesh)
    np.testing.assert_array_equal(alone.labels, ids[path])
    assert alone.seg_rule.startswith("per file")
    # the base given for a dataset wins over both
    np.testing.assert_array_equal(read_labels(lone, mesh, seg_base=1).labels, ids[path] - 1)
    assert read_label_names(lone, seg_base=1) == read.names
    # a gt/ folder where one file has a 0 is 0-based throughout
    other = tmp_path / "Set" / "gt"
    other.mkdir(parents=True)
    (other / "a.seg").write_bytes(path.read_bytes())
    np.testing.assert_array_equal(read_labels(other / "a.seg", mesh).labels, ids[path] - 1)
    (other / "b.seg").write_text("0\n1\n")
    assert seg_folder_base(other) == 0
    np.testing.assert_array_equal(read_labels(other / "a.seg", mesh).labels, ids[path])


# -- mismatches and broken files ---------------------------------------------------------------------
def test_count_mismatch_names_file_found_and_expected(human, tmp_path):
    mesh, lab = human
    other = load_mesh(SAMPLES / "octopus_125.off")
    psb = SAMPLES / "human_9_labels.txt"
    with pytest.raises(LabelError) as err:
        read_labels(psb, other)
    assert str(err.value).startswith(str(psb)) and str(other.n_faces) in str(err.value)
    bigger = load_mesh(SAMPLES / "plier_214.off")
    with pytest.raises(LabelError) as err:
        read_labels(psb, bigger)
    assert str(mesh.n_faces) in str(err.value) and str(bigger.n_faces) in str(err.value)

    seg = tmp_path / "short.seg"
    seg.write_text("\n".join(["0"] * (mesh.n_faces - 2)))
    with pytest.raises(LabelError, match=rf"{mesh.n_faces - 2} face labels.*{mesh.n_faces} faces"):
        read_labels(seg, mesh)
    ply = tmp_path / "h.ply"
    write_labelled_ply(ply, mesh, lab.labels, lab.names)
    with pytest.raises(LabelError, match=rf"{mesh.n_faces} face labels.*{other.n_faces} faces"):
        read_labels(ply, other)


BAD_LABELS = [
    ("few_labels.txt", "head\n1 2 3\ntorso\n", "labels 3 faces, but the mesh has 5274 faces"),
    ("first_labels.txt", "1 2 3\nhead\n", "before any label name"),
    ("empty_labels.txt", "", "empty"),
    ("word_labels.txt", "head\n1 two 3\n", "not a number"),
    ("zero_labels.txt", "head\n0 1 2\n", "count from 1"),
    ("twice_labels.txt", None, "more than once"),
    ("float.seg", "0.5\n" * 5, "not an integer"),
    ("nolabel.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
     "no per-face 'label'"),
    ("broken.ply", "ply\nformat ascii 1.0\nelement face 5\nproperty int label\nend_header\n1 2\n", "ends early"),
    ("labels.csv", "1,2", "unsupported"),
]


@pytest.mark.parametrize("name,content,problem", BAD_LABELS, ids=[b[0] for b in BAD_LABELS])
def test_bad_label_files(human, tmp_path, name, content, problem):
    mesh, _ = human
    path = tmp_path / name
    if content is None:  # every face listed, face 1 twice
        content = "a\n" + " ".join(map(str, range(1, mesh.n_faces + 1))) + "\nb\n1\n"
    path.write_text(content)
    with pytest.raises(LabelError) as err:
        read_labels(path, mesh)
    assert str(err.value).startswith(str(path))
    assert problem.lower() in str(err.value).lower()


def test_missing_label_file(human, tmp_path):
    with pytest.raises(LabelError, match="no such"):
        read_labels(tmp_path / "absent.seg", human[0])


@pytest.fixture(scope="module")
def fuzz_label_files(human, tmp_path_factory):
    mesh, lab = human
    folder = tmp_path_factory.mktemp("label_sources")
    write_labelled_ply(folder / "h.ply", mesh, lab.labels, lab.names)
    write_seg(folder / "h.seg", mesh, lab.labels)
    return {
        "_labels.txt": (SAMPLES / "human_9_labels.txt").read_bytes(),
        ".seg": (folder / "h.seg").read_bytes(),
        ".ply": (folder / "h.ply").read_bytes(),
    }


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["_labels.txt", ".seg", ".ply"]), random=st.booleans(), noise=st.binary(max_size=300),
       cut=st.floats(0, 1), flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=4))
def test_broken_label_files_give_labels_or_label_error(human, fuzz_label_files, tmp_path, kind, random, noise, cut,
                                                        flips):
    mesh, _ = human
    if random:
        data = noise
    else:
        data = bytearray(fuzz_label_files[kind])
        for where, value in flips:
            data[int(where * (len(data) - 1))] = value
        data = bytes(data[: int(cut * len(data))] if cut < 0.95 else data)
    path = tmp_path / f"fuzz{kind}"
    path.write_bytes(data)
    try:
        read = read_labels(path, mesh)
    except LabelError as exc:
        assert str(exc).startswith(str(path))
        return
    assert read.labels.shape == (mesh.n_faces,)
    assert read.labels.min() >= -1 and read.labels.max() < max(len(read.names), 1)


# -- atomic exports --------------------------------------------------------------------------------------
@pytest.mark.parametrize("writer", ["ply", "seg"])
def test_interrupted_export_leaves_the_old_file_intact(human, tmp_path, monkeypatch, writer):
    mesh, lab = human
    path = tmp_path / f"out.{writer}"
    write = (lambda: write_labelled_ply(path, mesh, lab.labels, lab.names)) if writer == "ply" else (
        lambda: write_seg(path, mesh, lab.labels))
    write()
    before = path.read_bytes()
    real_atomic_write = labels_module.atomic_write

    class Boom(Exception):
        pass

    @contextlib.contextmanager
    def failing_atomic_write(target, mode="wb"):
        with real_atomic_write(target, mode) as f:
            class HalfWriter:
                def write(self, data):
                    f.write(data[: len(data) // 2])
                    raise Boom("disk pulled out mid-write")
            yield HalfWriter()

    monkeypatch.setattr(labels_module, "atomic_write", failing_atomic_write)
    lab_changed = (lab.labels + 1) % len(lab.names)
    with pytest.raises(Boom):
        if writer == "ply":
            write_labelled_ply(path, mesh, lab_changed, lab.names)
        else:
            write_seg(path, mesh, lab_changed)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary file left behind


# -- palette and lookup ------------------------------------------------------------------------------
def test_palette_is_fixed_distinct_and_cycles():
    colours = palette(45)
    assert colours.shape == (45, 3) and colours.dtype == np.uint8
    assert len({tuple(c) for c in colours[:20]}) == 20
    np.testing.assert_array_equal(colours[20:40], colours[:20])
    np.testing.assert_array_equal(palette(3), colours[:3])
    assert palette(0).shape == (0, 3)
    with pytest.raises(ValueError):
        palette(-1)


def test_find_labels_beside(tmp_path, human):
    mesh, lab = human
    assert find_labels_beside(SAMPLES / "human_9.off") == SAMPLES / "human_9_labels.txt"
    (tmp_path / "Cups" / "shapes").mkdir(parents=True)
    (tmp_path / "Cups" / "gt").mkdir()
    off = write_off(tmp_path / "Cups" / "shapes" / "7.off", mesh.vertices, mesh.faces.tolist())
    assert find_labels_beside(off) is None
    write_seg(tmp_path / "Cups" / "gt" / "7.seg", mesh, lab.labels)
    assert find_labels_beside(off) == tmp_path / "Cups" / "gt" / "7.seg"
    ply = tmp_path / "h.ply"
    write_labelled_ply(ply, mesh, lab.labels, lab.names)
    assert find_labels_beside(ply) == ply
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(str(tmp_path / "plain.ply"))
    assert find_labels_beside(tmp_path / "plain.ply") is None
