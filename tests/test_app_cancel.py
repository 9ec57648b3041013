"""Issue #22 bugs 5 and 6 in the real window under Xvfb, on a real 50,984-face PSB mesh (the bundled model):
a cut superseded by a new slider value is cancelled in the compute process and the last value is what
shows; a running cut is shown as such (progress, stale mark, Cancel); Cancel stops a cut; a Segment
started during a cut starts and the cut is cancelled; closing during a cut returns without waiting for it;
Cancel during features stops inside the feature computation."""
from __future__ import annotations

import time

import numpy as np
import pytest
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from PySide6 import QtCore

from app import compute
from app import document as doc
from sfcn_core.atomic import atomic_write_bytes
from sfcn_core.read_mesh import load_mesh

pytestmark = pytest.mark.gui

SLOW_VALUE = 75  # slider position of smoothness 30 (10x the default): a cut of several seconds on this mesh
SLOWEST_VALUE = 100  # smoothness 300: moves of seconds each


@pytest.fixture(scope="module")
def armadillo(psb_root):
    return psb_root / "Armadillo" / "284.off"


@pytest.fixture
def segmented(qtbot, tmp_path, armadillo):
    w = open_window(qtbot, settings_file(tmp_path))
    w.open_mesh(armadillo)
    wait_idle(qtbot, w)
    qtbot.waitUntil(lambda: w.chooser.current_models() is not None, timeout=WAIT_MS)
    job = w.segment()
    wait_idle(qtbot, w)
    assert job.outcome == "succeeded", w.last_error
    assert w.document.current == doc.REFINED
    return w


def _start_cut(qtbot, w, value):
    """Move the slider to ``value`` and wait until the cut runs in the compute process."""
    w.model_panel.slider.setValue(value)
    qtbot.waitUntil(lambda: w.busy("refine"), timeout=WAIT_MS)
    job = w.runner.get("refine")
    qtbot.wait(300)  # well inside the cut (it lasts seconds)
    assert job.is_running()
    return job


def test_a_superseded_cut_is_cancelled_and_the_last_value_shows(qtbot, segmented):
    w = segmented
    client = compute.shared_client()
    shown_before = w.document.smoothness
    cancelled_before = len(client.cancel_seconds)
    first = _start_cut(qtbot, w, SLOW_VALUE)
    slow = w.model_panel.smoothness()
    # while it runs: the progress bar shows the cut (not "done"), the shown labels are marked stale, Cancel is on
    assert f"graph cut at smoothness {slow:.3g}" in w.model_panel.progress.format()
    assert f"cutting at {slow:.3g}" in w.cut_status.text() and f"{shown_before:.3g}" in w.cut_status.text()
    assert w.model_panel.cancel_button.isEnabled() and w.cancel_action.isEnabled()
    w.model_panel.slider.setValue(45)  # a new value supersedes the running cut
    wanted = w.model_panel.smoothness()
    wait_idle(qtbot, w)
    assert first.outcome == "cancelled"
    assert len(client.cancel_seconds) == cancelled_before + 1  # the compute process answered "cancelled"
    assert w.refine.cancelled_cuts == 1
    d = w.document
    assert d.smoothness == pytest.approx(wanted)
    expected = d.segmentation.refiner.refine(wanted)  # the compute process's cut of the shown segmentation
    np.testing.assert_array_equal(d.refined, expected)
    np.testing.assert_array_equal(w.viewport.quantity.values, expected)
    assert w.model_panel.progress.format() == "done" and w.cut_status.text() == ""
    assert not w.model_panel.cancel_button.isEnabled()
    assert not w.last_error


def test_a_cut_in_a_fork_is_killed_when_superseded_and_cuts_as_in_the_child(qtbot, segmented, monkeypatch):
    """From `compute.FORK_CUT_FACES` faces (here: every mesh) a cut runs in a fork of the compute process:
    a superseded one is killed (no process of it is left), and a fork's cut is the child's own."""
    from pathlib import Path

    w = segmented
    client = compute.shared_client()
    monkeypatch.setattr(compute, "FORK_CUT_FACES", 0)
    first = _start_cut(qtbot, w, SLOWEST_VALUE)  # single moves of seconds: only a kill stops it mid-move
    pid = client.pid()
    children = Path(f"/proc/{pid}/task/{pid}/children")
    assert children.read_text().split()  # the fork is cutting
    w.model_panel.slider.setValue(45)
    wanted = w.model_panel.smoothness()
    wait_idle(qtbot, w)
    assert first.outcome == "cancelled" and w.refine.cancelled_cuts == 1
    assert children.read_text().split() == []  # killed and reaped
    forked = w.document.refined.copy()
    assert w.document.smoothness == pytest.approx(wanted)
    monkeypatch.setattr(compute, "FORK_CUT_FACES", 10**9)
    np.testing.assert_array_equal(forked, w.document.segmentation.refiner.refine(wanted))


def test_a_segments_cut_in_a_fork_is_the_childs_own(qtbot, tmp_path, sample_mesh_path, monkeypatch):
    """From `compute.FORK_CUT_FACES` faces (here: every mesh) a Segment's own cut also runs in a fork (so
    Cancel kills it); its labels are the ones the compute process's refiner gives at that smoothness."""
    w = open_window(qtbot, settings_file(tmp_path))
    w.open_mesh(sample_mesh_path)
    wait_idle(qtbot, w)
    qtbot.waitUntil(lambda: w.chooser.current_models() is not None, timeout=WAIT_MS)
    monkeypatch.setattr(compute, "FORK_CUT_FACES", 0)
    job = w.segment()
    stages = []
    job.progress.connect(lambda stage, fraction: stages.append((stage, fraction)))
    wait_idle(qtbot, w)
    assert job.outcome == "succeeded", w.last_error
    assert ("graphcut", 0.0) in stages and ("graphcut", 1.0) in stages
    monkeypatch.setattr(compute, "FORK_CUT_FACES", 10**9)
    d = w.document
    np.testing.assert_array_equal(d.refined, d.segmentation.refiner.refine(d.smoothness))
    assert w.stage_seconds["graphcut"] > 0


def test_cancel_stops_a_cut_and_the_slider_shows_the_shown_cut(qtbot, segmented):
    w = segmented
    d = w.document
    refined, smoothness = d.refined.copy(), d.smoothness
    slider_before = w.model_panel.slider.value()
    job = _start_cut(qtbot, w, SLOW_VALUE)
    qtbot.mouseClick(w.model_panel.cancel_button, QtCore.Qt.LeftButton)
    wait_idle(qtbot, w)
    assert job.outcome == "cancelled"
    np.testing.assert_array_equal(d.refined, refined)  # the shown labels stay, and are what the slider says
    assert d.smoothness == smoothness and w.model_panel.slider.value() == slider_before
    assert w.model_panel.progress.format() == "graph cut cancelled" and w.cut_status.text() == ""
    assert not w.model_panel.cancel_button.isEnabled()


def test_segment_during_a_cut_starts_and_cancels_the_cut(qtbot, segmented):
    w = segmented
    cut = _start_cut(qtbot, w, SLOW_VALUE)
    wanted = w.model_panel.smoothness()
    run = w.segment()
    assert run is not None and run.is_running()  # it started, it did not wait for the cut
    stages = []
    run.progress.connect(lambda stage, _fraction: stages.append(stage))
    qtbot.waitUntil(lambda: not cut.is_running(), timeout=WAIT_MS)
    assert cut.outcome == "cancelled"
    assert run.is_running() or run.outcome == "succeeded"
    wait_idle(qtbot, w)
    assert run.outcome == "succeeded", w.last_error
    assert "features" in stages
    d = w.document
    assert d.smoothness == pytest.approx(wanted)  # the Segment cut at the slider's value itself
    np.testing.assert_array_equal(d.refined, d.segmentation.refiner.refine(wanted))


def test_closing_during_a_cut_returns_without_waiting_for_it(qtbot, segmented):
    w = segmented
    job = _start_cut(qtbot, w, SLOWEST_VALUE)  # a cut of many seconds, single moves of seconds
    started = time.perf_counter()
    w.close()
    seconds = time.perf_counter() - started
    assert not job.is_running() or job.wait(0)
    assert seconds < 8, seconds  # a sanity bound only (the cut alone lasts longer); the bench times it


def _moved_copy(tmp_path, source) -> str:
    """``source`` stretched a little (a shape nothing cached), as an OFF file."""
    mesh = load_mesh(source)
    vertices = mesh.vertices * (1.0, 1.011, 0.993)
    lines = ["OFF", f"{mesh.n_vertices} {mesh.n_faces} 0"]
    lines += [" ".join(f"{c:.9g}" for c in v) for v in vertices]
    lines += ["3 " + " ".join(map(str, f)) for f in mesh.faces]
    path = tmp_path / "stretched.off"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return str(path)


def test_cancel_during_features_stops_inside_the_feature_computation(qtbot, tmp_path, armadillo):
    w = open_window(qtbot, settings_file(tmp_path))
    w.open_mesh(_moved_copy(tmp_path, armadillo))
    wait_idle(qtbot, w)
    qtbot.waitUntil(lambda: w.chooser.current_models() is not None, timeout=WAIT_MS)
    job = w.segment()
    reports = []
    job.progress.connect(lambda stage, fraction: reports.append((stage, fraction)))
    # inside the computation: the preparation reports 0.1 when the features start, the computation after
    qtbot.waitUntil(lambda: any(s == "features" and 0.1 < f < 1.0 for s, f in reports), timeout=WAIT_MS)
    qtbot.mouseClick(w.model_panel.cancel_button, QtCore.Qt.LeftButton)
    wait_idle(qtbot, w)
    assert job.outcome == "cancelled"
    assert ("features", 1.0) not in reports and not any(s != "features" for s, _ in reports), reports
    assert w.model_panel.progress.format() == "cancelled" and w.document.predicted is None
