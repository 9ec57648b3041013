"""The viewer with two bundled models (a models folder named by $SFCN_MODELS_DIR: the real psb19 and a tiny
real COSEG model of Vases and Chairs): the model list offers both together, the category list has the
categories of both, and Segment as Vases uses the COSEG model, in the compute process too."""
from __future__ import annotations

import pytest
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from _tiny_model import COSEG, PSB19, tiny_coseg_model_path
from PySide6 import QtCore

from app.tasks import BUNDLED
from sfcn_core import models
from sfcn_core.resources import resource_path

pytestmark = pytest.mark.gui


@pytest.fixture
def window(qtbot, tmp_path, monkeypatch):
    folder = tmp_path / "models"
    folder.mkdir()
    (folder / "coseg.safetensors").symlink_to(tiny_coseg_model_path())
    (folder / "psb19.safetensors").symlink_to(PSB19)
    monkeypatch.setenv(models.MODELS_DIR_ENV, str(folder))
    w = open_window(qtbot, settings_file(tmp_path))
    qtbot.waitUntil(lambda: not w.busy("model") and w.chooser.current_models() is not None, timeout=WAIT_MS)
    w.models_folder = folder
    return w


def test_segment_as_vases_uses_the_coseg_model(qtbot, window):
    chooser, panel = window.chooser, window.model_panel
    assert chooser.current_path() == BUNDLED  # the first entry: every bundled model, automatic category
    assert chooser.model_paths() == [str(window.models_folder / n) for n in ("coseg.safetensors", "psb19.safetensors")]
    listed = [panel.category_combo.itemText(i) for i in range(panel.category_combo.count())]
    assert listed[0] == "Automatic" and {"Vases", "Chairs", "Human", "Vase"} <= set(listed[1:])
    assert len(listed) == 1 + 19 + 2
    panel.category_combo.setCurrentIndex(listed.index("Vases"))
    assert chooser.category() == "Vases"
    window.open_mesh(COSEG / "Vases" / "shapes" / "0003.obj")
    wait_idle(qtbot, window)
    qtbot.mouseClick(panel.segment_button, QtCore.Qt.LeftButton)
    wait_idle(qtbot, window)
    job = window.runner.get("segment")
    assert job.outcome == "succeeded", window.last_error
    result = job.result
    assert result.category == "Vases" and result.model_path == str(window.models_folder / "coseg.safetensors")
    assert result.label_names == [f"Vases/segment_{k}" for k in range(4)]
    assert result.probabilities.shape == (window.document.mesh.n_faces, 4)


def test_fine_tuning_starts_from_the_model_that_segmented_the_mesh(qtbot, window):
    """With every bundled model chosen, the Train dialog's fine-tune base is the one that made the shown
    segmentation (a COSEG vase: the COSEG model; a PSB human: psb19), and the first listed before any."""
    folder = window.models_folder
    assert window.open_training().base_edit.text() == str(folder / "coseg.safetensors")
    window.training_dialog.hide()
    for mesh, model in ((COSEG / "Vases" / "shapes" / "0003.obj", "coseg.safetensors"),
                        (resource_path("samples", "human_9.off"), "psb19.safetensors")):
        window.open_mesh(mesh)
        wait_idle(qtbot, window)
        window.segment()
        wait_idle(qtbot, window)
        assert window.document.segmentation.model_path == str(folder / model), window.last_error
        assert window.open_training().base_edit.text() == str(folder / model)
        window.training_dialog.hide()
