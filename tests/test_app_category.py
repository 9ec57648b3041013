"""The viewer's automatic category with the bundled model, in the real window: a mesh that fits no category
gets the prompt with its three most likely categories, and choosing one segments again as it; a human from
another source is segmented without a question."""
from __future__ import annotations

from pathlib import Path

import pytest
import trimesh
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from PySide6 import QtCore

pytestmark = pytest.mark.gui

HUMAN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "human_other" / "Human" / "scape__mesh013.obj"


@pytest.fixture
def window(qtbot, tmp_path):
    w = open_window(qtbot, settings_file(tmp_path))
    qtbot.waitUntil(lambda: not w.busy("model") and w.chooser.current_models() is not None, timeout=WAIT_MS)
    assert w.chooser.category() is None  # automatic
    return w


def _segment(qtbot, window, path):
    window.open_mesh(path)
    wait_idle(qtbot, window)
    qtbot.mouseClick(window.model_panel.segment_button, QtCore.Qt.LeftButton)
    wait_idle(qtbot, window)
    job = window.runner.get("segment")
    assert job.outcome == "succeeded", window.last_error
    return job.result


def test_no_category_fits_asks_and_the_answer_segments_again(qtbot, window, tmp_path):
    torus = tmp_path / "torus.off"
    trimesh.creation.torus(1.0, 0.3, major_sections=96, minor_sections=48).export(torus)
    result = _segment(qtbot, window, torus)
    assert not result.category_confident
    prompt = window.category_prompt
    assert prompt.isVisible()
    top = sorted(result.category_scores, key=lambda c: -result.category_scores[c])[:3]
    assert [b.text() for b in prompt.buttons] == [f"{c} {result.category_scores[c]:.2f}" for c in top]
    assert result.category in prompt.label.text() and "not confident" in window.statusBar().currentMessage()
    # the second most likely: segmented again as it, the choice shown in the category list
    qtbot.mouseClick(prompt.buttons[1], QtCore.Qt.LeftButton)
    assert not prompt.isVisible()
    wait_idle(qtbot, window)
    again = window.runner.get("segment")
    assert again.outcome == "succeeded" and again.result is not result, window.last_error
    assert again.result.category == top[1] == window.chooser.category() == window.document.category
    assert not prompt.isVisible()  # a given category asks nothing


def test_keep_hides_the_prompt_and_a_fitting_mesh_asks_nothing(qtbot, window, tmp_path):
    torus = tmp_path / "torus.off"
    trimesh.creation.torus(1.0, 0.3, major_sections=96, minor_sections=48).export(torus)
    _segment(qtbot, window, torus)
    prompt = window.category_prompt
    assert prompt.isVisible()
    qtbot.mouseClick(prompt.keep_button, QtCore.Qt.LeftButton)
    assert not prompt.isVisible() and window.chooser.category() is None
    result = _segment(qtbot, window, HUMAN)
    assert result.category == "Human" and result.category_confident
    assert not prompt.isVisible()
    message = window.statusBar().currentMessage()
    assert "segmented as Human (automatic: Human" in message
