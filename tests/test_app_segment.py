"""Segment in the real window against `sfcn segment` and `sfcn eval`, the smoothness slider against
`graphcut.Refiner`, cancelling a run, and a second click while running. A tiny model is trained for real
(`sfcn train`, a few seconds) so these tests need no bundled model."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from PySide6 import QtCore  # noqa: E402

from app import document as doc  # noqa: E402
from sfcn_core.labels import read_labels, strip_category  # noqa: E402
from sfcn_core.mesh import from_arrays  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

pytestmark = pytest.mark.gui

from sfcn_core.resources import resource_path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = resource_path("samples")


def sfcn(*args, check=True) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT,
                            capture_output=True, text=True, timeout=600)
    if check and result.returncode != 0:
        raise AssertionError(f"sfcn {' '.join(map(str, args))} failed:\n{result.stderr}")
    return result


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory, psb_root) -> Path:
    out = tmp_path_factory.mktemp("tiny_model")
    sfcn("train", psb_root, "--categories", "Human", "--max-shapes", 3, "--out", out, "--epochs", 30,
         "--width", 0.125, "--work-faces", 1000, "--threads", 1, "--progress", "none")
    return out / "model.safetensors"


@pytest.fixture
def window(qtbot, tmp_path, tiny_model):
    w = open_window(qtbot, settings_file(tmp_path))
    w.add_model(tiny_model)
    qtbot.waitUntil(lambda: not w.busy("model"), timeout=WAIT_MS)
    assert str(tiny_model.resolve()) in w.chooser.models, w.last_error
    return w


@pytest.fixture
def segmented(qtbot, window, sample_mesh_path):
    window.open_mesh(sample_mesh_path)
    wait_idle(qtbot, window)
    qtbot.mouseClick(window.model_panel.segment_button, QtCore.Qt.LeftButton)
    first = window.runner.get("segment")
    assert first is not None and first.is_running()
    assert window.segment() is None  # a second click while running starts nothing
    qtbot.mouseClick(window.model_panel.segment_button, QtCore.Qt.LeftButton)
    assert window.runner.get("segment") is first
    wait_idle(qtbot, window)
    assert first.outcome == "succeeded", window.last_error
    return window


def test_segment_matches_the_command_line(segmented, tiny_model, sample_mesh_path, tmp_path):
    w = segmented
    out = tmp_path / "cli.ply"
    report = json.loads(sfcn("segment", sample_mesh_path, "--model", tiny_model, "-o", out, "--json").stdout)
    from sfcn_core.labels import read_labels as read

    mesh = w.document.mesh
    cli_labels = read(out, mesh)
    assert w.document.label_names == report["label_names"]
    # the PLY names a label as the user reads it ("lowerleg"), its category in a header comment of its own
    assert [strip_category(n, report["category"]) for n in report["label_names"]] == cli_labels.names
    assert f"comment category {report['category']}" in out.read_bytes().split(b"end_header")[0].decode()
    assert w.document.category == report["category"]
    np.testing.assert_array_equal(w.document.refined, cli_labels.labels)
    assert w.document.current == doc.REFINED
    np.testing.assert_array_equal(w.viewport.quantity.values, cli_labels.labels)
    counts = np.bincount(mesh.to_source_faces(w.document.refined), minlength=len(report["label_names"]))
    assert dict(zip(report["label_names"], counts.tolist())) == report["labels"]
    for stage in ("features", "pyramid", "network", "graphcut"):
        assert stage in w.times_status.text()
    assert w.model_panel.progress.format() == "done"
    # every quantity the segmentation adds is there and each is a valid per-face array
    for name in (doc.PREDICTED, doc.REFINED, doc.CONFIDENCE, doc.ENTROPY, doc.ERRORS_PREDICTED, doc.ERRORS_REFINED,
                 doc.GROUND_TRUTH, doc.AGD, "shape_context[0]", "spin_image[0]"):
        w.document.set_current(name)
        assert w.viewport.quantity.name == name
        assert w.viewport.quantity.values.shape == (mesh.n_faces,)
    np.testing.assert_allclose(w.document.quantities[doc.CONFIDENCE].values, w.document.probabilities.max(axis=1))


def test_ground_truth_accuracy_equals_sfcn_eval(segmented, tiny_model, sample_mesh_path, tmp_path):
    w = segmented
    dataset = tmp_path / "dataset" / "Human"
    dataset.mkdir(parents=True)
    (dataset / "9.off").symlink_to(sample_mesh_path)
    (dataset / "9_labels.txt").symlink_to(SAMPLES / "human_9_labels.txt")
    sfcn("eval", dataset.parent, "--model", tiny_model, "--json", tmp_path / "eval.json")
    row = json.loads((tmp_path / "eval.json").read_text())["shapes"][0]
    shown = w.truth_panel.accuracies
    assert shown[doc.PREDICTED] == pytest.approx(row["accuracy"], abs=1e-9)
    assert shown[doc.REFINED] == pytest.approx(row["accuracy_graphcut"], abs=1e-9)
    assert f"{100 * row['accuracy']:.2f}%" in w.truth_panel.accuracy_label.text()

    # and an independent computation, names matched by hand, for accuracy and one label's precision/recall
    mesh = w.document.mesh
    truth = read_labels(SAMPLES / "human_9_labels.txt", mesh)
    model_names = [n.split("/", 1)[-1] for n in w.document.label_names]
    to_model = np.array([model_names.index(n) if n in model_names else -2 for n in truth.names])
    truth_ids = to_model[truth.labels]
    area = mesh.face_areas
    refined = w.document.refined
    assert shown[doc.REFINED] == pytest.approx(area[refined == truth_ids].sum() / area.sum(), abs=1e-9)
    both = (refined == truth_ids) & (truth_ids >= 0)
    k = int(np.bincount(truth_ids[both], weights=area[both]).argmax())  # a label both predicted and true
    hit = area[(refined == k) & (truth_ids == k)].sum()
    precision, recall = hit / area[refined == k].sum(), hit / area[truth_ids == k].sum()
    table = w.truth_panel.table
    assert table.item(k, 0).text() == model_names[k]
    assert table.item(k, 1).text() == f"{100 * precision:.1f}%"
    assert table.item(k, 2).text() == f"{100 * recall:.1f}%"
    # the errors quantity marks exactly the wrongly labelled faces
    np.testing.assert_array_equal(w.document.quantities[doc.ERRORS_REFINED].values, (refined != truth_ids).astype(int))
    # side by side: ground truth on the left, the refined labels on the right
    w.set_side_by_side(True)
    assert w.compare_viewport.quantity.name == doc.GROUND_TRUTH
    assert w.viewport.quantity.name == doc.REFINED
    # the table is rebuilt only when its texts change (the edit mode shows the comparison after every dab)
    kept = table.item(k, 1)
    w.truth_panel.show_comparison(w.document)
    assert table.item(k, 1) is kept
    relabelled = refined.copy()
    relabelled[refined == k] = (k + 1) % len(model_names)  # label k gone: its precision is undefined now
    w.document.set_refined(relabelled, w.document.smoothness)
    assert table.item(k, 1) is not kept and table.item(k, 1).text() == "-"
    assert table.item(k, 2).text() == "0.0%"
    w.document.set_refined(refined, w.document.smoothness)
    assert table.item(k, 1).text() == f"{100 * precision:.1f}%"


def test_smoothness_slider_reruns_only_the_cut(qtbot, segmented):
    from sfcn_core.graphcut import Refiner

    w = segmented
    mesh, probs = w.document.mesh, w.document.probabilities
    features_before = w.document.features
    slider = w.model_panel.slider
    refined = {}
    for end in (0, slider.maximum()):
        for value in (end + 5 if end == 0 else end - 5, end):  # two quick moves: one debounced cut at the end
            slider.setValue(value)
        wait_idle(qtbot, w)
        expected = Refiner(mesh, probs).refine(w.model_panel.smoothness())
        np.testing.assert_array_equal(w.document.refined, expected)
        assert w.document.smoothness == pytest.approx(w.model_panel.smoothness())
        assert w.viewport.quantity.name == doc.REFINED
        np.testing.assert_array_equal(w.viewport.quantity.values, expected)
        refined[end] = expected
    assert (refined[0] != refined[slider.maximum()]).any()  # a much smoother cut changes labels
    assert w.document.features is features_before  # nothing but the cut was recomputed
    # graph cut off: the refined labels go, the prediction stays shown
    w.model_panel.graphcut_check.setChecked(False)
    assert doc.REFINED not in w.document.quantities and w.document.current == doc.PREDICTED
    w.model_panel.graphcut_check.setChecked(True)
    wait_idle(qtbot, w)
    assert w.document.current == doc.REFINED


def test_cancel_a_run(qtbot, window, tmp_path):
    w = window
    mesh = load_mesh(SAMPLES / "airplane_74.off")
    moved = from_arrays(mesh.vertices * 1.001 + 0.01, mesh.faces)  # new geometry: nothing cached
    path = tmp_path / "airplane_moved.off"
    from sfcn_core.atomic import atomic_write_bytes

    lines = ["OFF", f"{moved.n_vertices} {moved.n_faces} 0"]
    lines += [" ".join(f"{c:.9g}" for c in v) for v in moved.vertices]
    lines += ["3 " + " ".join(map(str, f)) for f in moved.faces]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    w.open_mesh(path)
    wait_idle(qtbot, w)
    job = w.segment()
    assert job is not None and w.model_panel.cancel_button.isEnabled()
    qtbot.mouseClick(w.model_panel.cancel_button, QtCore.Qt.LeftButton)
    wait_idle(qtbot, w)
    assert job.outcome == "cancelled"
    assert w.document.predicted is None and doc.PREDICTED not in w.document.quantities
    assert w.model_panel.progress.format() == "cancelled"
    assert w.model_panel.segment_button.isEnabled() and not w.model_panel.cancel_button.isEnabled()
    assert not w.last_error


def _moved_copy(tmp_path, name="airplane_74", scale=1.001) -> Path:
    """A sample with new geometry (nothing cached), so a run lasts long enough to interrupt."""
    from sfcn_core.atomic import atomic_write_bytes

    mesh = load_mesh(SAMPLES / f"{name}.off")
    vertices = mesh.vertices * scale + 0.01
    lines = ["OFF", f"{mesh.n_vertices} {mesh.n_faces} 0"]
    lines += [" ".join(f"{c:.9g}" for c in v) for v in vertices]
    lines += ["3 " + " ".join(map(str, f)) for f in mesh.faces]
    path = tmp_path / f"{name}_moved.off"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path


def test_compute_process_dying_is_reported_and_the_next_run_works(qtbot, window, tmp_path):
    import signal

    from app import compute

    w = window
    w.open_mesh(_moved_copy(tmp_path, "chair_114", scale=0.999))
    wait_idle(qtbot, w)
    client = compute.shared_client()
    job = w.segment()
    killed = []

    def kill(_stage, _fraction):
        pid = client.pid()
        if not killed and pid is not None:
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)

    job.progress.connect(kill)
    wait_idle(qtbot, w)
    assert killed and job.outcome == "failed"
    assert "compute process stopped" in w.last_error
    assert w.document.predicted is None and w.isVisible()
    w.error_box.close()
    again = w.segment()
    wait_idle(qtbot, w)
    assert again.outcome == "succeeded", w.last_error
    assert client.pid() not in (None, killed[0])
    assert w.document.predicted is not None


def test_an_inside_out_file_is_segmented_as_the_original_and_the_status_says_so(qtbot, window, tmp_path, tiny_model):
    """The window shows what the preparation repaired, and the labels are the original file's (here: the
    command line's on the sample itself)."""
    from sfcn_core.atomic import atomic_write_bytes

    w = window
    mesh = load_mesh(SAMPLES / "human_9.off")
    lines = ["OFF", f"{mesh.n_vertices} {mesh.n_faces} 0"]
    lines += [" ".join(repr(float(c)) for c in v) for v in mesh.vertices]
    lines += ["3 " + " ".join(map(str, f[::-1])) for f in mesh.faces]
    path = tmp_path / "human_inside_out.off"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    w.open_mesh(path)
    wait_idle(qtbot, w)
    job = w.segment()
    wait_idle(qtbot, w)
    assert job.outcome == "succeeded", w.last_error
    message = w.statusBar().currentMessage()
    assert f"reversed {mesh.n_faces:,} of {mesh.n_faces:,} triangles to one outward winding" in message, message
    out = tmp_path / "original.ply"
    sfcn("segment", SAMPLES / "human_9.off", "--model", tiny_model, "--category", w.document.category, "-o", out)
    np.testing.assert_array_equal(w.document.refined, read_labels(out, mesh).labels)


def test_a_mesh_without_area_fails_with_the_librarys_message_in_the_message_box(qtbot, window, tmp_path):
    """The compute process's SFCNError reaches the message box word for word (no type name, no traceback
    text), and the window stays usable."""
    from sfcn_core.atomic import atomic_write_bytes

    w = window
    mesh = load_mesh(SAMPLES / "human_9.off")
    lines = ["OFF", f"{mesh.n_vertices} {mesh.n_faces} 0"]
    lines += ["0 0 0"] * mesh.n_vertices  # every vertex at one point: every face has zero area
    lines += ["3 " + " ".join(map(str, f)) for f in mesh.faces]
    path = tmp_path / "collapsed.off"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    w.open_mesh(path)
    wait_idle(qtbot, w)
    assert w.document.mesh is not None, w.last_error
    job = w.segment()
    wait_idle(qtbot, w)
    expected = (f"{path}: every triangle has zero area (the vertices lie on a line or at one point); there is "
                "no surface to segment")
    assert job.outcome == "failed" and job.error == expected
    assert w.last_error == expected and w.error_box.text() == expected and w.error_box.isVisible()
    assert w.document.predicted is None and w.model_panel.segment_button.isEnabled()


def test_progress_bursts_repaint_the_bar_at_most_every_interval(qtbot):
    """A job reporting progress in bursts (the features' chunks) repaints the bar at once, then only with the
    latest value when `PROGRESS_INTERVAL_MS` ends; a final state drops whatever was still waiting."""
    from app.panels import ModelPanel

    panel = ModelPanel()
    qtbot.addWidget(panel)
    shown = []
    panel.progress.valueChanged.connect(shown.append)
    for k in range(1, 21):  # 20 reports within a millisecond or two
        panel.show_progress("features", k / 20)
    assert shown == [50] and panel.progress.format() == "features %p%"  # the first at once, no other yet
    qtbot.waitUntil(lambda: shown[-1] == 1000, timeout=10 * ModelPanel.PROGRESS_INTERVAL_MS)
    assert shown == [50, 1000]  # the latest when the interval ended; the 18 between never painted
    panel.show_progress("graphcut", 0.5)  # waits: the bar changed less than an interval ago
    panel.show_state("done", 1000)
    qtbot.wait(3 * ModelPanel.PROGRESS_INTERVAL_MS)
    assert panel.progress.format() == "done" and panel.progress.value() == 1000 and shown == [50, 1000]
