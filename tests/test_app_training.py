"""The Train dialog runs `sfcn train --progress jsonl` as a real process: live curves, cancel, a failing
run, and a finished run whose model joins the picker."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("XDG_CACHE_HOME", tempfile.mkdtemp(prefix="sfcn_test_xdg_"))

from PySide6 import QtCore  # noqa: E402

from app.window import MainWindow  # noqa: E402

pytestmark = pytest.mark.gui
WAIT_MS = 180_000
TINY = "--max-shapes 2 --width 0.125 --work-faces 800 --threads 1"


@pytest.fixture
def window(qtbot, tmp_path):
    settings = QtCore.QSettings(str(tmp_path / "settings.ini"), QtCore.QSettings.IniFormat)
    w = MainWindow(settings=settings)
    w.resize(790, 580)
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    return w


def dialog_for(window, dataset, out, epochs, categories=("Human",)):
    dialog = window.open_training()
    dialog.dataset_edit.setText(str(dataset))
    dialog._fill_categories()
    dialog.set_categories(categories)
    dialog.epochs_spin.setValue(epochs)
    dialog.out_edit.setText(str(out))
    dialog.extra_edit.setText(TINY)
    return dialog


def test_train_then_cancel(qtbot, window, psb_root, tmp_path):
    dialog = dialog_for(window, psb_root, tmp_path / "run", epochs=500)
    assert dialog.categories() == ["Human"]
    assert dialog.category_list.count() == 19
    qtbot.mouseClick(dialog.start_button, QtCore.Qt.LeftButton)
    assert dialog.is_running() and not dialog.start_button.isEnabled()
    qtbot.waitUntil(lambda: len(dialog.loss_plot.series.get("loss", [])) >= 3, timeout=WAIT_MS)
    steps = [r for r in dialog.records if r.get("event") == "step"]
    assert dialog.loss_plot.series["loss"] == [(float(r["step"]), r["loss"]) for r in steps]
    assert dialog.accuracy_plot.series["train"] == [(float(r["step"]), r["train_accuracy"]) for r in steps]
    qtbot.mouseClick(dialog.cancel_button, QtCore.Qt.LeftButton)
    qtbot.waitUntil(lambda: not dialog.is_running(), timeout=30_000)
    assert dialog.state == "cancelled"
    assert dialog.start_button.isEnabled()
    assert window.model_panel.model_combo.findData(str((tmp_path / "run" / "model.safetensors").resolve())) < 0


def test_training_process_failing_is_reported(qtbot, window, tmp_path):
    missing = tmp_path / "no_such_dataset"
    dialog = dialog_for(window, missing, tmp_path / "run", epochs=1, categories=())
    dialog.start()
    qtbot.waitUntil(lambda: not dialog.is_running(), timeout=WAIT_MS)
    assert dialog.state == "crashed"
    assert "exit code" in dialog.status_label.text() and str(missing) in dialog.status_label.text()
    assert window.isVisible() and dialog.start_button.isEnabled()


def test_finished_training_adds_the_model(qtbot, window, psb_root, tmp_path):
    out = tmp_path / "run"
    dialog = dialog_for(window, psb_root, out, epochs=2)
    with qtbot.waitSignal(dialog.modelReady, timeout=WAIT_MS) as blocker:
        dialog.start()
    model = Path(blocker.args[0])
    assert model == out / "model.safetensors" and model.exists()
    assert dialog.state == "finished"
    accuracy = dialog.accuracy_plot.series
    assert len(accuracy["validation"]) == 2 and all(0 <= y <= 1 for _, y in accuracy["train"])
    combo = window.model_panel.model_combo
    assert combo.currentData() == str(model.resolve())
    qtbot.waitUntil(lambda: not window.busy("model"), timeout=WAIT_MS)
    cats = [window.model_panel.category_combo.itemData(i) for i in range(window.model_panel.category_combo.count())]
    assert cats == [None, "Human"]
