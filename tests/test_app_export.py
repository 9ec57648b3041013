"""`app.export.export_labels` without any window: a document with ground truth, then with refined labels,
written as PLY (read back by trimesh) and .seg; a segmented document in every kind, each read back by another
tool; the suffix a typed name lacks; folders that are missing or cannot be written in; nothing to export is
refused with one line."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from app import document as doc
from app.export import FILTERS, LABEL_KINDS, ExportError, export_labels, kind_for
from sfcn_core.errors import SFCNError
from sfcn_core.labels import WRITE_SUFFIXES, read_labels, strip_category
from sfcn_core.read_mesh import load_mesh


@pytest.fixture
def document(sample_mesh_path):
    d = doc.Document()
    d.set_mesh(load_mesh(sample_mesh_path))
    return d


def _ply_labels(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import trimesh

    loaded = trimesh.load(str(path), process=False)
    labels = np.asarray(loaded.metadata["_ply_raw"]["face"]["data"]["label"]).reshape(-1)
    return np.asarray(loaded.vertices), np.asarray(loaded.faces), labels


def test_export_ply_and_seg_of_the_shown_labels(document, sample_mesh_path, tmp_path):
    mesh = document.mesh
    truth = read_labels(str(sample_mesh_path).replace(".off", "_labels.txt"), mesh)
    document.set_ground_truth("truth.txt", truth.labels, truth.names)
    ply = tmp_path / "truth.ply"
    export_labels(document, "ply", ply)
    vertices, faces, labels = _ply_labels(ply)
    np.testing.assert_allclose(vertices, mesh.vertices, rtol=1e-6, atol=1e-6)  # float32 in the file
    np.testing.assert_array_equal(faces, mesh.faces)
    np.testing.assert_array_equal(labels, truth.labels)

    # refined labels win over the ground truth, as the window shows them
    refined = np.random.default_rng(0).integers(0, 3, mesh.n_faces)
    document.add_quantity(doc.REFINED, refined, doc.CATEGORICAL, label_names=("a", "b", "c"))
    export_labels(document, "ply", ply)  # replaced atomically
    np.testing.assert_array_equal(_ply_labels(ply)[2], refined)
    seg = tmp_path / "refined.seg"
    export_labels(document, "seg", seg)
    np.testing.assert_array_equal(np.loadtxt(seg, dtype=np.int64), mesh.to_source_faces(refined))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["refined.seg", "truth.ply"]  # no temporary files


def test_nothing_to_export_and_unknown_kind_are_refused(document, tmp_path):
    with pytest.raises(ExportError, match="^nothing to export: segment the mesh or load ground truth first$"):
        export_labels(document, "ply", tmp_path / "x.ply")
    with pytest.raises(SFCNError, match=r"x\.vtk: unknown export kind 'vtk'"):
        export_labels(document, "vtk", tmp_path / "x.vtk")
    assert not list(tmp_path.iterdir())


@pytest.fixture(scope="module")
def segmented(sample_mesh_path):
    """A document as the window has it after Segment with the bundled model: the sample, its ground truth,
    predicted and refined labels (no window: `Document` is the window's model)."""
    from sfcn_core import pipeline

    d = doc.Document()
    d.set_mesh(load_mesh(sample_mesh_path))
    truth = read_labels(str(sample_mesh_path).replace(".off", "_labels.txt"), d.mesh)
    d.set_ground_truth("truth.txt", truth.labels, truth.names)
    d.set_segmentation(pipeline.segment(d.mesh, pipeline.load_default_models()))
    return d


def test_every_kind_of_a_segmented_document_reads_back_in_another_tool(segmented, tmp_path):
    import pyvista
    import trimesh

    d = segmented
    mesh = d.mesh
    assert LABEL_KINDS == ("ply", "vtp", "obj", "seg") == tuple(s[1:] for s in WRITE_SUFFIXES)
    assert set(FILTERS) == {*LABEL_KINDS, "png"}
    labels, names = d.shown_labels()
    np.testing.assert_array_equal(labels, d.refined)  # the refined labels are the ones shown
    assert d.category == "Human" and len(np.unique(labels)) >= 5  # a real segmentation, several parts
    short = [strip_category(n) for n in names]  # "head": the category has its own header line
    written = {kind: export_labels(d, kind, tmp_path / f"human.{kind}") for kind in LABEL_KINDS}
    assert written == {kind: tmp_path / f"human.{kind}" for kind in LABEL_KINDS}

    # PLY: trimesh sees the face label property and the mesh; the header names the labels
    loaded = trimesh.load(str(written["ply"]), process=False)
    np.testing.assert_array_equal(loaded.metadata["_ply_raw"]["face"]["data"]["label"].reshape(-1), labels)
    np.testing.assert_array_equal(loaded.faces, mesh.faces)
    header = written["ply"].read_bytes().split(b"end_header")[0].decode()
    assert "comment category Human" in header.splitlines()
    assert [ln.split(" ", 3)[3] for ln in header.splitlines() if ln.startswith("comment label ")] == short
    # VTK PolyData: pyvista's `label` cell array and the names
    grid = pyvista.read(str(written["vtp"]))
    np.testing.assert_array_equal(grid.regular_faces, mesh.faces)
    np.testing.assert_array_equal(grid.cell_data["label"], labels)
    assert list(grid.field_data["label_names"]) == short
    # OBJ: trimesh gives one geometry per group, holding exactly that label's triangles
    scene = trimesh.load(str(written["obj"]), process=False, group_material=False, split_groups=True)
    counts = np.bincount(labels, minlength=len(names))
    assert {n: len(g.faces) for n, g in scene.geometry.items()} == {
        n: int(c) for n, c in zip(short, counts, strict=True) if c}
    for k, name in enumerate(short):
        if counts[k]:
            np.testing.assert_allclose(scene.geometry[name].vertices[scene.geometry[name].faces],
                                       mesh.vertices[mesh.faces[labels == k]], rtol=0, atol=0)
    # .seg: sfcn's reader, ids as written
    np.testing.assert_array_equal(read_labels(written["seg"], mesh).labels, labels)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"human.{k}" for k in LABEL_KINDS)


def test_each_export_says_what_made_its_labels(sample_mesh_path, tmp_path):
    """Refined labels at the slider's smoothness, the network's, the ground truth and kept labels: each export
    carries the lines of what made them (PLY comments, the .vtp field array read by pyvista)."""
    import hashlib

    import pyvista

    from sfcn_core import __version__, pipeline

    d = doc.Document()
    d.set_mesh(load_mesh(sample_mesh_path))
    truth = read_labels(str(sample_mesh_path).replace(".off", "_labels.txt"), d.mesh)
    d.set_ground_truth(str(tmp_path / "human_9_labels.txt"), truth.labels, truth.names)
    seg = pipeline.segment(d.mesh, pipeline.load_default_models())
    d.set_segmentation(seg)
    model = Path(seg.model.path)
    head = [f"sfcn {__version__}", f"model {model.name} sha256:{hashlib.sha256(model.read_bytes()).hexdigest()[:12]}",
            f"category Human (automatic: probability {seg.category_scores['Human']:.2f})"]
    assert len(seg.category_scores) > 1 and seg.category_confident

    def made_by(kind="ply"):
        path = export_labels(d, kind, tmp_path / f"out.{kind}")
        if kind == "vtp":
            return list(pyvista.read(str(path)).field_data["made_by"])
        header = path.read_bytes().split(b"end_header")[0].decode().splitlines()
        return [line[len("comment made_by "):] for line in header if line.startswith("comment made_by ")]

    assert made_by() == made_by("vtp") == head + [f"graph cut smoothness {seg.smoothness:g}"]
    d.set_refined(seg.cut(12.5), smoothness=12.5)  # the slider moved
    assert made_by() == head + ["graph cut smoothness 12.5"]
    kept = d.keep_labels()
    d.set_current(doc.PREDICTED)
    assert made_by() == head + ["network labels, no graph cut"]
    d.set_refined(seg.cut(1.0), smoothness=1.0)
    d.set_current(kept)  # kept labels keep what made them, whatever the slider does after
    assert made_by() == head + ["graph cut smoothness 12.5"]
    d.set_current(doc.GROUND_TRUTH)
    assert made_by() == [f"sfcn {__version__}", "ground truth read from human_9_labels.txt"]


def test_a_name_without_its_suffix_gets_the_kinds(segmented, tmp_path):
    import pyvista

    assert export_labels(segmented, "vtp", tmp_path / "shape") == tmp_path / "shape.vtp"
    np.testing.assert_array_equal(pyvista.read(str(tmp_path / "shape.vtp")).cell_data["label"], segmented.refined)
    assert export_labels(segmented, "ply", tmp_path / "shape.v2") == tmp_path / "shape.v2.ply"
    assert export_labels(segmented, "seg", tmp_path / "SHAPE.SEG") == tmp_path / "SHAPE.SEG"  # a suffix in capitals
    assert sorted(p.name for p in tmp_path.iterdir()) == ["SHAPE.SEG", "shape.v2.ply", "shape.vtp"]
    # the dialog's rule: a typed label suffix wins over the chosen filter, anything else takes the filter's
    assert [kind_for(name, "ply") for name in ("a.obj", "a.VTP", "a", "a.txt", "a.png")] == [
        "obj", "vtp", "ply", "ply", "ply"]
    assert kind_for("a.obj", "png") == "png"  # the screenshot dialog writes only PNG


def test_a_missing_or_unwritable_folder_is_refused_naming_the_file(segmented, tmp_path):
    missing = tmp_path / "no_such_folder" / "deeper" / "out.ply"
    with pytest.raises(ExportError, match=f"^{re.escape(str(missing))}: the folder "
                                          f"{re.escape(str(missing.parent))} does not exist$"):
        export_labels(segmented, "ply", missing)
    assert not (tmp_path / "no_such_folder").exists()  # not created behind the user's back
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(ExportError, match=f"^{re.escape(str(tmp_path / 'file.txt' / 'out.obj'))}: "):
        export_labels(segmented, "obj", tmp_path / "file.txt" / "out")
    (tmp_path / "taken.vtp").mkdir()
    with pytest.raises(ExportError, match=f"^{re.escape(str(tmp_path / 'taken.vtp'))}: is a folder, not a file$"):
        export_labels(segmented, "vtp", tmp_path / "taken")
    # a folder nobody may create files in, root included (a chmod 0o555 folder stops everyone but root, and
    # tests may run as root): the message names the target, never the hidden temporary file beside it
    target = Path("/sys") / "sfcn_export.seg"
    assert sys.platform.startswith("linux") and Path("/sys").is_dir()
    with pytest.raises(ExportError) as refused:
        export_labels(segmented, "seg", target)
    message = str(refused.value)
    assert message.startswith(f"{target}: cannot be written") and "/sys" in message.split(":", 1)[1]
    assert ".part" not in message and "\n" not in message
    assert not target.exists()
