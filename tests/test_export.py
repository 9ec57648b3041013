"""Exports other tools read with the labels intact (PLY quality, .vtp, grouped .obj), each read back by that
tool; the PLY header's names and category; and what `sfcn segment` does before and around the long work:
output checked first, a progress line per stage on a terminal only, the bundled categories in --help, a
warning for a flat mesh; atomic writes keep the mode of the file they replace."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import meshio
import numpy as np
import pytest
import pyvista
import trimesh
from _terminal import run_with_stderr_on_a_terminal
from _tiny_model import SAMPLES, tiny_model_path
from test_mesh import merge_into_quads, write_off

from sfcn_core import atomic, cli
from sfcn_core import labels as labels_module
from sfcn_core.labels import label_colours, read_labels, write_labelled_ply, write_labels, write_seg
from sfcn_core.read_mesh import load_mesh

ROOT = Path(__file__).resolve().parents[1]


def joint_names(names):
    """Label names as a joint model gives them: "Human/head"."""
    return [f"Human/{n}" for n in names]


@pytest.fixture(scope="module")
def human():
    mesh = load_mesh(SAMPLES / "human_9.off")
    lab = read_labels(SAMPLES / "human_9_labels.txt", mesh)
    labels = lab.labels.copy()
    labels[::97] = -1  # some unlabelled faces, which every format must keep apart
    return mesh, labels, lab.names


@pytest.fixture(scope="module")
def quads(human, tmp_path_factory):
    """human_9 with same-label triangle pairs merged into quads (a mix of triangles and quads) and per-face
    labels of the file's faces."""
    mesh, labels, names = human
    polygons, members = merge_into_quads(mesh, same_label=labels)
    quad_mesh = load_mesh(write_off(tmp_path_factory.mktemp("quads") / "quads.off", mesh.vertices, polygons))
    per_face = np.array([labels[m[0]] for m in members])
    return quad_mesh, quad_mesh.from_source_faces(per_face), per_face, polygons


def _header(path) -> list[str]:
    return Path(path).read_bytes().split(b"end_header")[0].decode().splitlines()


# -- PLY -------------------------------------------------------------------------------------------
def test_ply_says_the_names_a_user_reads_and_the_category_apart(human, tmp_path):
    mesh, labels, names = human
    path = tmp_path / "human.ply"
    write_labelled_ply(path, mesh, labels, joint_names(names))
    header = _header(path)
    assert header[:4] == ["ply", "format binary_little_endian 1.0", "comment written by sfcn (SFCN Viewer)",
                          "comment category Human"]
    assert [line for line in header if line.startswith("comment label ")] == [
        f"comment label {k} {n}" for k, n in enumerate(names)]
    back = read_labels(path, mesh)
    assert back.names == names
    np.testing.assert_array_equal(back.labels, labels)
    # an explicit category strips only its own prefix
    write_labelled_ply(path, mesh, labels, ["Human/head", "Ant/leg"] + names[2:], category="Human")
    assert "comment category Human" in _header(path) and "comment label 1 Ant/leg" in _header(path)


def test_older_files_with_the_category_in_every_name_read_as_the_new_ones(human, tmp_path):
    mesh, labels, names = human
    new = tmp_path / "new.ply"
    write_labelled_ply(new, mesh, labels, joint_names(names))
    head, body = new.read_bytes().split(b"end_header\n", 1)
    old_lines = [line for line in head.decode().splitlines() if line != "comment category Human"]
    old_lines = [f"comment label {line.split()[2]} Human/{line.split(None, 3)[3]}"
                 if line.startswith("comment label ") else line for line in old_lines]
    old = tmp_path / "old.ply"
    old.write_bytes(("\n".join(old_lines) + "\nend_header\n").encode() + body)
    assert "comment label 0 Human/" + names[0] in _header(old)  # the layout sfcn wrote before
    assert read_labels(old, mesh).names == read_labels(new, mesh).names == names
    # a PLY another program wrote keeps its names as they are, slashes and all
    other = tmp_path / "other.ply"
    other.write_bytes(b"\n".join(line.encode() for line in old_lines[:2] + old_lines[3:]) + b"\nend_header\n" + body)
    assert read_labels(other, mesh).names == [f"Human/{n}" for n in names]


def test_ply_quality_is_the_label_and_what_vtk_reads_of_it(human, tmp_path):
    mesh, labels, names = human
    path = tmp_path / "human.ply"
    write_labelled_ply(path, mesh, labels, names)
    raw = trimesh.load(str(path), process=False).metadata["_ply_raw"]["face"]["data"]
    assert raw["quality"].dtype == np.float32
    np.testing.assert_array_equal(raw["quality"], labels.astype(np.float32))
    np.testing.assert_array_equal(raw["label"], labels)
    # VTK's PLY reader (pyvista.read) gives the colours only: no label, no quality; hence the .vtp export
    grid = pyvista.read(str(path))
    assert set(grid.cell_data.keys()) == {"RGB"}
    np.testing.assert_array_equal(np.asarray(grid.cell_data["RGB"]), label_colours(labels))


def test_meshio_cannot_read_a_binary_ply_with_any_face_property(tmp_path):
    """The README's claim: meshio 5.3 reads the properties of a binary PLY's faces one after another for
    all faces (the file has them face by face), so any face property besides the corners breaks it,
    whatever its order or type; the same file without one reads."""
    vertices = np.random.default_rng(0).random((4, 3)).astype("<f4")
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3]])

    def ply(path, extra):
        props = [] if extra is None else [f"property {extra[0]} {extra[1]}"]
        header = ["ply", "format binary_little_endian 1.0", "element vertex 4", "property float x",
                  "property float y", "property float z", "element face 3",
                  "property list uchar int vertex_indices", *props, "end_header"]
        row = [("n", "u1"), ("v", "<i4", 3)] + ([] if extra is None else [("x", extra[2])])
        rows = np.zeros(3, row)
        rows["n"], rows["v"] = 3, faces
        path.write_bytes(("\n".join(header) + "\n").encode() + vertices.tobytes() + rows.tobytes())
        return str(path)

    np.testing.assert_array_equal(meshio.read(ply(tmp_path / "plain.ply", None)).cells[0].data, faces)
    for k, extra in enumerate([("int", "label", "<i4"), ("float", "quality", "<f4"), ("uchar", "red", "u1")]):
        with pytest.raises((ValueError, TypeError)):
            meshio.read(ply(tmp_path / f"extra{k}.ply", extra))


# -- VTK PolyData ----------------------------------------------------------------------------------
def test_vtp_gives_pyvista_the_labels_names_and_colours(human, tmp_path):
    mesh, labels, names = human
    path = tmp_path / "human.vtp"
    write_labels(path, mesh, labels, joint_names(names))
    grid = pyvista.read(str(path))
    assert grid.n_cells == mesh.n_faces and grid.n_points == mesh.n_vertices
    np.testing.assert_array_equal(grid.regular_faces, mesh.faces)
    np.testing.assert_allclose(grid.points, mesh.vertices, rtol=0, atol=0)
    assert np.asarray(grid.cell_data["label"]).dtype == np.int32
    np.testing.assert_array_equal(grid.cell_data["label"], labels)
    np.testing.assert_array_equal(np.asarray(grid.cell_data["RGB"]), label_colours(labels))
    assert list(grid.field_data["label_names"]) == names
    assert list(grid.field_data["category"]) == ["Human"]


def test_vtp_keeps_the_files_polygons(quads, tmp_path):
    quad_mesh, labels, per_face, polygons = quads
    path = tmp_path / "quads.vtp"
    write_labels(path, quad_mesh, labels, ["a", "b", "c", "d", "e", "f", "g", "h"])
    grid = pyvista.read(str(path))
    assert [list(p) for p in grid.irregular_faces] == polygons
    np.testing.assert_array_equal(grid.cell_data["label"], per_face)


# -- OBJ -------------------------------------------------------------------------------------------
def test_obj_has_one_group_per_label_for_trimesh_and_meshio(human, tmp_path):
    mesh, labels, names = human
    path = tmp_path / "human.obj"
    write_labels(path, mesh, labels, joint_names(names))
    counts = np.bincount(labels[labels >= 0], minlength=len(names))
    # trimesh: one geometry per group, named after it
    scene = trimesh.load(str(path), process=False, group_material=False, split_groups=True)
    by_group = {name: len(g.faces) for name, g in scene.geometry.items()}
    assert by_group == {**dict(zip(names, counts.tolist(), strict=True)), "unlabelled": int((labels < 0).sum())}
    for k, name in enumerate(names):  # each group holds that label's faces, in the file's order
        np.testing.assert_allclose(scene.geometry[name].vertices[scene.geometry[name].faces],
                                   mesh.vertices[mesh.faces[labels == k]], rtol=0, atol=0)
    # meshio: the k-th group is label k, unlabelled faces last
    read = meshio.read(str(path))
    group_of_block = [int(ids[0]) for ids in read.cell_data["obj:group_ids"]]
    assert group_of_block == list(range(len(names) + 1))
    assert [len(block.data) for block in read.cells] == counts.tolist() + [int((labels < 0).sum())]
    order = np.argsort(np.where(labels >= 0, labels, len(names)), kind="stable")
    np.testing.assert_array_equal(np.concatenate([block.data for block in read.cells]), mesh.faces[order])
    np.testing.assert_array_equal(read.points, mesh.vertices)
    lines = path.read_text().splitlines()
    assert lines[:3] == ["# written by sfcn (SFCN Viewer)", "# category Human", f"# label 0 {names[0]}"]


def test_obj_keeps_the_files_polygons_and_empty_labels(quads, tmp_path):
    quad_mesh, labels, per_face, polygons = quads
    names = ["upper leg", "b", "c", "d", "e", "f", "g", "h", "never used"]
    path = tmp_path / "quads.obj"
    write_labels(path, quad_mesh, labels, names)
    text = path.read_text()
    assert "\ng upper_leg\n" in text and text.endswith("g unlabelled\n" + text.split("g unlabelled\n")[1])
    assert "\ng never_used\ng unlabelled\n" in text  # an empty label keeps its group: group k is label k
    read = meshio.read(str(path))
    faces = [list(f) for block in read.cells for f in block.data.tolist()]
    order = np.argsort(np.where(per_face >= 0, per_face, len(names)), kind="stable")
    assert faces == [polygons[i] for i in order]
    group_faces = np.concatenate([np.full(len(b.data), int(ids[0])) for b, ids in
                                  zip(read.cells, read.cell_data["obj:group_ids"], strict=True)])
    np.testing.assert_array_equal(group_faces, np.where(per_face >= 0, per_face, len(names))[order])


def test_write_labels_picks_the_format_from_the_suffix(human, tmp_path):
    mesh, labels, names = human
    write_labels(tmp_path / "a.SEG", mesh, labels, names)
    write_seg(tmp_path / "b.seg", mesh, labels)
    assert (tmp_path / "a.SEG").read_bytes() == (tmp_path / "b.seg").read_bytes()
    write_labels(tmp_path / "a.ply", mesh, labels, names)
    write_labelled_ply(tmp_path / "b.ply", mesh, labels, names)
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    with pytest.raises(ValueError, match=r"a\.stl: cannot write labels as '\.stl'"):
        write_labels(tmp_path / "a.stl", mesh, labels, names)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.SEG", "a.ply", "b.ply", "b.seg"]
    assert cli.WRITE_SUFFIXES == labels_module.WRITE_SUFFIXES  # cli keeps its own copy: no numpy at start-up


# -- atomic writes keep permissions ----------------------------------------------------------------
def test_replacing_a_file_keeps_its_mode_and_new_files_get_the_umask(human, tmp_path):
    mesh, labels, names = human
    for mode in (0o444, 0o640, 0o600):
        path = tmp_path / f"kept_{mode:o}.ply"
        write_labelled_ply(path, mesh, labels, names)
        os.chmod(path, mode)
        write_labelled_ply(path, mesh, np.zeros_like(labels), names)
        assert stat.S_IMODE(path.stat().st_mode) == mode
        assert read_labels(path, mesh).labels.max() == 0  # replaced, read-only or not
    old = os.umask(0o027)
    try:
        assert atomic._umask() == 0o027
        write_labelled_ply(tmp_path / "new.ply", mesh, labels, names)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.ply").stat().st_mode) == 0o640  # 0o666 less the umask, not 0600
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


def test_atomic_writes_without_fchmod_and_text_in_utf8(human, tmp_path, monkeypatch):
    """As on Windows before Python 3.13 (no os.fchmod) an export still writes; text goes out as UTF-8
    whatever the system's code page."""
    mesh, labels, names = human
    monkeypatch.delattr(os, "fchmod")
    write_labelled_ply(tmp_path / "out.ply", mesh, labels, names)
    np.testing.assert_array_equal(read_labels(tmp_path / "out.ply", mesh).labels, labels)
    with atomic.atomic_write(tmp_path / "names.txt", "w") as f:
        f.write("Vase/t\u00eate \u2713\n")
    assert (tmp_path / "names.txt").read_bytes() == "Vase/t\u00eate \u2713\n".encode("utf-8")
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


def test_output_problem(tmp_path):
    (tmp_path / "file.txt").write_text("x")
    assert atomic.output_problem(tmp_path) == "is a folder, not a file"
    assert atomic.output_problem(tmp_path / "file.txt" / "out.ply") == (
        f"cannot be written: {tmp_path / 'file.txt'} is not a folder")
    assert atomic.output_problem(tmp_path / "file.txt" / "sub" / "out.ply").endswith("file.txt is not a folder")
    assert atomic.output_problem(tmp_path / "new" / "sub" / "out.ply") is None  # atomic_write makes them
    assert atomic.output_problem(tmp_path / "file.txt") is None


# -- sfcn segment ----------------------------------------------------------------------------------
def sfcn(*args, stderr=subprocess.PIPE, timeout=300):
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    return subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT, env=env,
                          stdout=subprocess.PIPE, stderr=stderr, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def model_path():
    return tiny_model_path()


@pytest.mark.parametrize("case", ["under a file", "a folder", "suffix"])
def test_an_output_that_cannot_be_written_fails_before_any_work(tmp_path, case):
    (tmp_path / "somefile.txt").write_text("x")
    out = {"under a file": tmp_path / "somefile.txt" / "out.ply", "a folder": tmp_path / "out.vtp",
           "suffix": tmp_path / "out.stl"}[case]
    if case == "a folder":
        out.mkdir()
    started = time.perf_counter()
    # neither the mesh nor the model exists: the output is what is checked first
    done = sfcn("segment", tmp_path / "missing.off", "--model", tmp_path / "missing.safetensors", "-o", out)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith(f"sfcn: error: {out}: ") and done.stderr.count("\n") == 1, done.stderr
    assert {"under a file": "somefile.txt is not a folder", "a folder": "is a folder, not a file",
            "suffix": "must be one of .ply, .vtp, .obj, .seg"}[case] in done.stderr
    assert time.perf_counter() - started < 20  # python start-up; no torch, no model


def test_help_lists_the_bundled_categories_without_torch():
    from sfcn_core import models

    assert cli._bundled_model_files() == models.bundled_model_paths()
    expected = set()
    for path in models.bundled_model_paths():
        expected |= set(models.read_header(path)[1]["categories"])
    assert len(expected) == 19 + 3  # psb19's and the COSEG model's
    code = ("import sys\nfrom sfcn_core import cli\ntry:\n    cli.main(['segment', '--help'])\n"
            "except SystemExit:\n    pass\nprint('torch imported' if 'torch' in sys.modules else 'no torch')")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    text = " ".join(done.stdout.split())
    assert text.endswith("no torch")
    line = text.split("categories of the bundled models (--category): ")[1].removesuffix(" no torch")
    assert set(line.split(", ")) == expected


def test_progress_lines_on_a_terminal_only(tmp_path, model_path):
    mesh = SAMPLES / "plier_214.off"
    rc, stdout, terminal = run_with_stderr_on_a_terminal("segment", mesh, "--model", model_path, "--category",
                                                          "Plier", "-o", tmp_path / "a.ply")
    assert rc == 0, terminal
    assert stdout.splitlines()[-1] == f"wrote {tmp_path / 'a.ply'}"
    finals = [part.strip() for part in terminal.replace("\r\n", "\n").replace("\r", "\n").split("\n") if part.strip()]
    for stage in ("features", "pyramid", "network", "graphcut"):
        assert any(line.startswith(f"{stage} 100%|") for line in finals), terminal
    # --json on the same terminal: no progress, one JSON object on stdout
    rc, stdout, terminal = run_with_stderr_on_a_terminal("segment", mesh, "--model", model_path, "--category",
                                                          "Plier", "-o", tmp_path / "b.ply", "--json")
    assert rc == 0 and terminal == "", terminal
    assert stdout.startswith("{") and stdout.count("\n") == 1
    # stderr a pipe (a log, another program): nothing extra either
    done = sfcn("segment", mesh, "--model", model_path, "--category", "Plier", "-o", tmp_path / "c.obj")
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert done.stdout.splitlines()[-1] == f"wrote {tmp_path / 'c.obj'}"
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()


def test_a_flat_mesh_gets_one_warning(tmp_path, model_path):
    n = 30
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 0.6, n))
    rotation = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    vertices = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1) @ rotation.T + [3, -2, 1]
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None]).ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + n], 1), np.stack([i + 1, i + n + 1, i + n], 1)])
    flat = write_off(tmp_path / "flat.off", vertices, faces.tolist())
    out = tmp_path / "flat.vtp"
    done = sfcn("segment", flat, "--model", model_path, "--category", "Plier", "-o", out, "--json")
    assert done.returncode == 0, done.stderr
    assert done.stderr == (f"sfcn: warning: {flat}: every vertex lies on one plane: no category can read a "
                           "shape without depth, the labels are a guess\n")
    assert pyvista.read(str(out)).n_cells == len(faces)
    # a thin but real solid is not flat
    vertices[:, :] += np.outer(np.sin(7 * x.ravel()) * 1e-3, rotation[:, 2])
    bent = write_off(tmp_path / "bent.off", vertices, faces.tolist())
    done = sfcn("segment", bent, "--model", model_path, "--category", "Plier", "-o", out, "--json")
    assert done.returncode == 0 and "plane" not in done.stderr, done.stderr
