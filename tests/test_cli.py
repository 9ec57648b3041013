"""`sfcn segment`, `sfcn eval` and `sfcn demo` as a user runs them (subprocesses), files read back by
independent readers."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _tiny_model import SAMPLES, check_report_schema, independent_accuracy, tiny_dataset, tiny_model_path

from sfcn_core import models, pipeline

ROOT = Path(__file__).resolve().parents[1]


def sfcn(*args, timeout=300):
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    return subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def model_path():
    return tiny_model_path()


def _ply_labels(path):
    """Per-face labels and header comments of a labelled PLY, read by trimesh (not our reader)."""
    import trimesh

    loaded = trimesh.load(str(path), process=False)
    face_data = loaded.metadata["_ply_raw"]["face"]["data"]
    header = Path(path).read_bytes().split(b"end_header")[0].decode()
    comments = [line.split(" ", 3)[2:] for line in header.splitlines() if line.startswith("comment label ")]
    return loaded, np.asarray(face_data["label"]).reshape(-1), comments


def test_segment_json_and_labelled_ply(tmp_path, model_path):
    out = tmp_path / "out.ply"
    mesh_path = SAMPLES / "plier_214.off"
    done = sfcn("segment", mesh_path, "--model", model_path, "--category", "Plier", "-o", out, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)  # exactly one JSON object on stdout
    assert set(report) == {"faces", "category", "category_given", "category_scores", "category_confident",
                           "label_names", "labels", "seconds"}
    assert report["category_given"] is True and report["category_scores"] is None
    assert set(report["seconds"]) == {"load", "features", "pyramid", "network", "graphcut", "total"}
    assert report["seconds"]["total"] >= report["seconds"]["network"] > 0
    assert report["category"] == "Plier" and report["faces"] == 7604
    assert report["label_names"] == ["Plier/handle", "Plier/edge", "Plier/center"]
    loaded, face_labels, comments = _ply_labels(out)
    assert len(loaded.faces) == 7604 and face_labels.shape == (7604,)
    # the file says what a user reads: "handle", with the category on its own header line
    assert comments == [[str(k), name.split("/", 1)[1]] for k, name in enumerate(report["label_names"])]
    assert "\ncomment category Plier\n" in out.read_bytes().split(b"end_header")[0].decode()
    counts = np.bincount(face_labels, minlength=len(report["label_names"]))
    assert {name: int(c) for name, c in zip(report["label_names"], counts)} == report["labels"]
    # the file's labels are the pipeline's graph-cut labels
    from sfcn_core.read_mesh import load_mesh

    seg = pipeline.segment(load_mesh(mesh_path), pipeline.load_models([model_path]), category="Plier")
    np.testing.assert_array_equal(face_labels, seg.refined)
    # and the file says what made them: release, model file by its SHA-256, category, the cut's smoothness
    import hashlib

    from sfcn_core import __version__

    digest = hashlib.sha256(Path(model_path).read_bytes()).hexdigest()[:12]
    header = out.read_bytes().split(b"end_header")[0].decode().splitlines()
    assert [line[len("comment made_by "):] for line in header if line.startswith("comment made_by ")] == [
        f"sfcn {__version__}", f"model {Path(model_path).name} sha256:{digest}", "category Plier",
        f"graph cut smoothness {seg.smoothness:g}"]
    obj = tmp_path / "out.obj"
    done = sfcn("segment", mesh_path, "--model", model_path, "--category", "Plier", "--no-graphcut", "-o", obj)
    assert done.returncode == 0, done.stderr
    made_by = [line[len("# made_by "):] for line in obj.read_text().splitlines() if line.startswith("# made_by ")]
    assert made_by[2:] == ["category Plier", "network labels, no graph cut"]


def test_segment_says_what_it_repaired_and_labels_the_file_as_the_original(tmp_path, model_path):
    """An inside-out copy of a sample, as an exporter that reverses windings writes it: one warning line
    on stderr says what was reversed; the labels are those of the original file."""
    import trimesh

    from sfcn_core.read_mesh import load_mesh

    original = load_mesh(SAMPLES / "plier_214.off")
    flipped = tmp_path / "inside_out.ply"
    trimesh.Trimesh(original.vertices, original.faces[:, ::-1], process=False).export(flipped)
    out = tmp_path / "out.ply"
    done = sfcn("segment", flipped, "--model", model_path, "--category", "Plier", "-o", out, "--json")
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip() == (f"sfcn: warning: {flipped}: reversed 7,604 of 7,604 triangles to one "
                                   "outward winding")
    json.loads(done.stdout)
    loaded, face_labels, _ = _ply_labels(out)
    np.testing.assert_array_equal(loaded.faces, original.faces[:, ::-1])  # the user's windings, kept
    seg = pipeline.segment(original, pipeline.load_models([model_path]), category="Plier")
    np.testing.assert_array_equal(face_labels, seg.refined)


def test_segment_text_output_chooses_the_category(tmp_path, model_path):
    out = tmp_path / "human.ply"
    done = sfcn("segment", SAMPLES / "human_9.off", "--model", model_path, "--no-graphcut", "-o", out)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].endswith("human_9.off: 5274 faces")
    assert lines[1].startswith("category: ") and "chosen automatically" in lines[1]
    for stage in ("load", "features", "pyramid", "network", "graphcut", "total"):
        assert f"{stage} " in lines[-2]
    assert lines[-1] == f"wrote {out}" and out.exists()


@pytest.mark.parametrize("case", ["missing mesh", "not a mesh", "bad model", "truncated model", "bad category",
                                  "bad output"])
def test_bad_input_gives_one_line_and_status_2(tmp_path, model_path, case):
    mesh, model, extra, out = SAMPLES / "human_9.off", model_path, [], tmp_path / "out.ply"
    if case == "missing mesh":
        mesh = tmp_path / "nothing.off"
        expected = str(mesh)
    elif case == "not a mesh":
        mesh = tmp_path / "broken.off"
        mesh.write_text("OFF\n3 1 0\n0 0 0\n1 0 zero\n")
        expected = str(mesh)
    elif case == "bad model":
        model = tmp_path / "model.safetensors"
        model.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all}")
        expected = str(model)
    elif case == "truncated model":
        model = tmp_path / "cut.safetensors"
        model.write_bytes(Path(model_path).read_bytes()[:-1000])
        expected = f"{model}: truncated"
    elif case == "bad category":
        extra = ["--category", "Chair"]
        expected = "no category 'Chair'"
    else:
        out = tmp_path / "out.txt"
        expected = str(out)
    done = sfcn("segment", mesh, "--model", model, *extra, "-o", out)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sfcn: error: ") and expected in lines[0], done.stderr
    assert "Traceback" not in done.stderr


def test_eval_json(tmp_path, model_path):
    root = tiny_dataset(tmp_path / "data")
    out = tmp_path / "eval.json"
    done = sfcn("eval", root, "--model", model_path, "--json", out)
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())
    check_report_schema(report)
    model = models.load_model(model_path)
    for row in report["shapes"]:
        path = Path(row["mesh"])
        acc, acc_cut = independent_accuracy(path, path.with_name(path.stem + "_labels.txt"), row["category"], model)
        assert row["accuracy"] == pytest.approx(acc, abs=1e-9)
        assert row["accuracy_graphcut"] == pytest.approx(acc_cut, abs=1e-9)
        face, face_cut = independent_accuracy(path, path.with_name(path.stem + "_labels.txt"), row["category"], model,
                                              per_face=True)
        assert (row["face_accuracy"], row["face_accuracy_graphcut"]) == pytest.approx((face, face_cut), abs=1e-12)
    assert f"{report['mean']['accuracy']:.4f}" in done.stdout.splitlines()[-2]
    assert f"per face {report['mean']['face_accuracy']:.4f}" in done.stdout.splitlines()[-2]
    # the model was trained on these very shapes: said on stderr, the figures are not held-out
    assert "2 of the 2 shapes were used to train the model" in done.stderr


def _png(path):
    from PIL import Image

    image = np.asarray(Image.open(path).convert("RGB"))
    assert image.shape == (900, 1200, 3)
    # the mesh is drawn: a good share of pixels differ from the white background, in several colours
    drawn = np.any(image < 240, axis=2)
    assert 0.05 < drawn.mean() < 0.9
    assert len(np.unique(image[drawn].reshape(-1, 3) // 32, axis=0)) >= 3
    return image


def test_demo_segments_and_renders_with_a_legend(tmp_path, model_path):
    out = tmp_path / "demo"
    done = sfcn("demo", SAMPLES / "human_9.off", "--out", out, "--model", model_path)
    assert done.returncode == 0, done.stderr
    assert "category Human" in done.stdout or "category Plier" in done.stdout
    image = _png(out / "sample.png")
    _, face_labels, comments = _ply_labels(out / "sample_labelled.ply")
    assert face_labels.shape == (5274,) and len(comments) >= 3
    # the legend shows every label's palette colour unshaded
    from sfcn_core.labels import palette

    pixels = image.reshape(-1, 3).astype(int)
    for colour in palette(len(comments)):
        assert np.any(np.abs(pixels - colour).max(axis=1) <= 3), colour


def test_demo_without_model(tmp_path):
    out = tmp_path / "demo"
    done = sfcn("demo", SAMPLES / "human_9.off", "--out", out)
    assert done.returncode == 0, done.stderr
    _png(out / "sample.png")
    if models.bundled_model_paths():
        assert (out / "sample_labelled.ply").exists() and "category" in done.stdout
    else:
        assert "no bundled model" in done.stdout and "AGD" in done.stdout
        assert not (out / "sample_labelled.ply").exists()


def test_eval_on_workers_writes_the_serial_report(tmp_path, model_path):
    root = tiny_dataset(tmp_path / "data")
    serial, parallel = tmp_path / "serial.json", tmp_path / "parallel.json"
    assert sfcn("eval", root, "--model", model_path, "--json", serial).returncode == 0
    done = sfcn("eval", root, "--model", model_path, "--json", parallel, "--workers", "2")
    assert done.returncode == 0, done.stderr
    a, b = json.loads(serial.read_text()), json.loads(parallel.read_text())
    for report in (a, b):
        for row in report["shapes"]:
            assert row.pop("seconds") > 0
    assert a == b and len(a["shapes"]) == 2
    bad = sfcn("eval", root, "--model", model_path, "--workers", "0")
    assert bad.returncode == 2 and bad.stderr.strip() == "sfcn: error: --workers must be at least 1, got 0"


def test_segment_as_vases_uses_the_bundled_coseg_model(tmp_path, coseg_root):
    """`sfcn segment MESH --category vases` without --model: the bundled COSEG model labels a COSEG vase in
    its set's names, and its labels match the shape's COSEG ground truth (1-based ids: segment_<id-1>), read
    without our reader, on most faces (a train-split shape: the ensemble's members saw it, all but one)."""
    assert {"coseg.safetensors", "psb19.safetensors"} <= {p.name for p in models.bundled_model_paths()}
    out = tmp_path / "vase.ply"
    done = sfcn("segment", coseg_root / "Vases" / "shapes" / "0003.obj", "--category", "vases", "-o", out, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["category"] == "Vases" and report["label_names"] == [f"Vases/segment_{k}" for k in range(4)]
    loaded, face_labels, comments = _ply_labels(out)
    assert comments == [[str(k), f"segment_{k}"] for k in range(4)]
    truth = np.loadtxt(coseg_root / "Vases" / "gt" / "0003.seg", dtype=np.int64) - 1
    assert face_labels.shape == truth.shape == (1000,)
    assert np.mean(face_labels == truth) > 0.9
