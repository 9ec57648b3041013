"""The Train dialog runs `sfcn train --progress jsonl` as a real process: live curves, cancel, a failing
run, and a finished run whose model joins the picker."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from PySide6 import QtCore, QtWidgets  # noqa: E402

pytestmark = pytest.mark.gui
TINY = "--max-shapes 2 --width 0.125 --work-faces 800 --threads 1"


@pytest.fixture
def window(qtbot, tmp_path):
    return open_window(qtbot, settings_file(tmp_path))


def dialog_for(window, dataset, out, epochs, categories=("Human",)):
    dialog = window.open_training()
    dialog.dataset_edit.setText(str(dataset))
    dialog.fill_categories()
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
    # the pyqtgraph curves hold the same points, the loss on a log axis
    x, y = dialog.loss_plot.curves["loss"].getOriginalDataset()
    np.testing.assert_array_equal(x, [r["step"] for r in steps])
    np.testing.assert_array_equal(y, [r["loss"] for r in steps])
    np.testing.assert_allclose(dialog.loss_plot.curves["loss"].getData()[1], np.log10([r["loss"] for r in steps]))
    np.testing.assert_array_equal(dialog.accuracy_plot.curves["train"].getOriginalDataset()[1],
                                  [r["train_accuracy"] for r in steps])
    assert not dialog.grab().isNull()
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


def test_dataset_folder_is_remembered_and_the_run_needs_no_checkout(qtbot, psb_root, tmp_path):
    """Nothing remembered: the development set beside this checkout. A run started from a relative path
    gets absolute paths, runs in the user's home (not the code's folder, which is site-packages when
    installed) and is remembered: the next dialog offers that folder; one since deleted is not offered."""
    from app.training import DATASET_KEY, TrainingDialog

    settings = QtCore.QSettings(str(tmp_path / "settings.ini"), QtCore.QSettings.IniFormat)
    first = TrainingDialog(settings=settings)
    qtbot.addWidget(first)
    assert first.dataset_edit.text() == str(psb_root) and first.category_list.count() == 19
    mine = tmp_path / "my shapes"
    (mine / "Chair").mkdir(parents=True)  # a category folder, but no labelled mesh in it
    first.dataset_edit.setText(os.path.relpath(mine))
    first.fill_categories()
    assert [first.category_list.item(i).text() for i in range(first.category_list.count())] == ["Chair"]
    first.out_edit.setText(str(tmp_path / "run"))
    first.epochs_spin.setValue(1)
    assert first.command()[1:6] == ["-m", "sfcn_core.cli", "train", str(mine), "--out"]
    assert first.start()
    assert first.process.workingDirectory() == QtCore.QDir.homePath() != str(Path.cwd())
    qtbot.waitUntil(lambda: not first.is_running(), timeout=WAIT_MS)
    assert first.state == "crashed" and f"{mine}: no labelled meshes found" in first.status_label.text()
    assert settings.value(DATASET_KEY) == str(mine)

    second = TrainingDialog(settings=settings)
    qtbot.addWidget(second)
    assert second.dataset_edit.text() == str(mine) and second.category_list.count() == 1
    (mine / "Chair").rmdir()
    mine.rmdir()
    assert TrainingDialog(settings=settings).dataset_edit.text() == str(psb_root)  # gone: not offered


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
    epochs = [r for r in dialog.records if r.get("event") == "epoch"]
    x, y = dialog.accuracy_plot.curves["validation"].getOriginalDataset()
    np.testing.assert_array_equal(x, [r["step"] for r in epochs])
    np.testing.assert_array_equal(y, [r["val_accuracy"] for r in epochs])
    combo = window.model_panel.model_combo
    assert combo.currentData() == str(model.resolve())
    qtbot.waitUntil(lambda: not window.busy("model"), timeout=WAIT_MS)
    cats = [window.model_panel.category_combo.itemData(i) for i in range(window.model_panel.category_combo.count())]
    assert cats == [None, "Human"]


def _pixels_of(image, colour) -> int:
    """How many pixels of a QImage are within a few levels of ``colour`` ("#rrggbb")."""
    from PySide6 import QtGui

    rgb = np.array(QtGui.QColor(colour).getRgb()[:3])
    image = image.convertToFormat(QtGui.QImage.Format_RGB888)
    pixels = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(), image.bytesPerLine())
    pixels = pixels[:, : 3 * image.width()].reshape(image.height(), image.width(), 3).astype(int)
    return int((np.abs(pixels - rgb).max(axis=2) <= 8).sum())


def _tick_labels(plot, side) -> list[str]:
    """The labels the axis draws for the current view."""
    axis = plot.plot.getAxis(side)
    lo, hi = plot.plot.viewRange()[0 if side == "bottom" else 1]
    return [t for spacing, values in axis.tickValues(lo, hi, 300) for t in axis.tickStrings(values, 1.0, spacing) if t]


def test_training_plots_have_axes_log_loss_and_zoom(qtbot, tmp_path):
    """The plots draw under Xvfb: value axes that follow the data, a log loss axis, a curve per series
    whose points are the reported ones, and a zoom that changes the shown range."""
    from app.export import save_qimage_png
    from app.plots import COLOURS, CurvePlot
    from app.training import TrainingDialog

    dialog = TrainingDialog(settings=QtCore.QSettings(str(tmp_path / "settings.ini"), QtCore.QSettings.IniFormat))
    qtbot.addWidget(dialog)
    dialog.show()
    qtbot.waitExposed(dialog)
    steps = np.arange(1, 41)
    losses = 3.0 * np.exp(-steps / 8.0) + 0.05  # 3.05 .. 0.07: two decades
    accuracy = 1 - losses / 4
    for s, loss, acc in zip(steps, losses, accuracy):
        dialog.loss_plot.add_point("loss", s, loss)
        dialog.accuracy_plot.add_point("train", s, acc)
    dialog.accuracy_plot.add_point("validation", 40, 0.8)
    dialog.loss_plot.add_point("loss", 41, float("nan"))  # not drawn
    QtWidgets.QApplication.processEvents()
    loss = dialog.loss_plot
    assert loss.plot.getAxis("left").logMode and not dialog.accuracy_plot.plot.getAxis("left").logMode
    x, y = loss.curves["loss"].getOriginalDataset()
    np.testing.assert_array_equal(x, steps)
    np.testing.assert_array_equal(y, losses)
    np.testing.assert_allclose(loss.curves["loss"].getData()[1], np.log10(losses))
    assert loss.series["loss"] == list(zip(steps.astype(float).tolist(), losses.tolist()))
    (x0, x1), (y0, y1) = loss.plot.viewRange()
    assert x0 <= 1 and x1 >= 40 and y0 <= np.log10(losses.min()) and y1 >= np.log10(losses.max())
    assert dialog.accuracy_plot.plot.viewRange()[1] == pytest.approx([-0.02, 1.02], abs=1e-6)
    labels = [item[1].text for item in dialog.accuracy_plot.legend.items]
    assert labels == [f"train {accuracy[-1]:.3f}", "validation 0.800"]
    # the axes carry values: tick labels over the data's range; on the log axis 1, 2 and 5 of each decade
    ticks = [v for level in loss.plot.getAxis("bottom").tickValues(x0, x1, 300) for v in level[1]]
    assert ticks and min(ticks) <= 10 and max(ticks) >= 30
    left = _tick_labels(loss, "left")
    assert {"0.1", "0.2", "0.5", "1", "2"} <= set(left) and "0.3" not in left
    narrow = CurvePlot("loss", "step", "loss", log_y=True)  # less than a decade: round linear steps
    qtbot.addWidget(narrow)
    for s, value in zip(steps, 1.7 + losses / 3):
        narrow.add_point("loss", s, value)
    narrow.show()
    qtbot.waitExposed(narrow)
    QtWidgets.QApplication.processEvents()
    assert {"1.8", "2", "2.2", "2.4"} <= set(_tick_labels(narrow, "left"))

    image = dialog.grab().toImage()
    save_qimage_png(tmp_path / "training.png", image)  # what a reviewer would look at
    assert (tmp_path / "training.png").stat().st_size > 5000
    assert _pixels_of(loss.grab().toImage(), COLOURS[0]) > 100  # the loss curve is drawn
    assert _pixels_of(dialog.accuracy_plot.grab().toImage(), COLOURS[1]) > 10  # the validation point's legend

    loss.plot.getViewBox().scaleBy((0.5, 1.0))  # zoom in x, as the mouse wheel does
    (z0, z1), _ = loss.plot.viewRange()
    assert z1 - z0 == pytest.approx((x1 - x0) / 2)
    loss.clear()
    assert loss.series == {} and not loss.curves and loss.plot.getViewBox().autoRangeEnabled()[0]


def test_a_cancelled_runs_kill_does_not_reach_the_next_run(qtbot, window, psb_root, tmp_path, monkeypatch):
    """Cancel, then Start again before the cancelled run's kill timer fires: the timer was for the
    cancelled process, so the new run keeps going past it."""
    from app import training

    monkeypatch.setattr(training, "KILL_AFTER_MS", 1500)  # the real 5 s, shortened: the timing is the point
    dialog = dialog_for(window, psb_root, tmp_path / "run", epochs=500)
    assert dialog.start()
    first = dialog.process
    qtbot.waitUntil(lambda: first.state() == QtCore.QProcess.Running, timeout=30_000)
    dialog.cancel()
    qtbot.waitUntil(lambda: not dialog.is_running(), timeout=30_000)
    assert dialog.state == "cancelled"
    assert dialog.start()
    second = dialog.process
    assert second is not first
    qtbot.wait(training.KILL_AFTER_MS + 1500)
    assert second.state() == QtCore.QProcess.Running and dialog.state == "running", dialog.status_label.text()
    dialog.cancel()
    qtbot.waitUntil(lambda: not dialog.is_running(), timeout=30_000)
    assert dialog.state == "cancelled"


def test_an_unbalanced_quote_in_the_options_is_reported_and_starts_nothing(qtbot, window, psb_root, tmp_path):
    dialog = dialog_for(window, psb_root, tmp_path / "run", epochs=1)
    dialog.extra_edit.setText('--width "0.25')
    qtbot.mouseClick(dialog.start_button, QtCore.Qt.LeftButton)  # a ValueError here would escape the slot
    assert dialog.process is None and not dialog.is_running()
    assert dialog.state == "idle" and dialog.start_button.isEnabled()
    assert dialog.status_label.text() == 'Options: no closing quotation in --width "0.25: nothing started.'
    assert not (tmp_path / "run").exists()


def test_without_torch_the_dialog_says_what_to_install_and_starts_nothing(qtbot, window, psb_root, tmp_path,
                                                                          monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "torch", None)  # Python's own "this module cannot be imported"
    dialog = dialog_for(window, psb_root, tmp_path / "run", epochs=1)
    qtbot.mouseClick(dialog.start_button, QtCore.Qt.LeftButton)
    assert dialog.process is None and not dialog.is_running()
    assert dialog.state == "idle" and dialog.start_button.isEnabled()
    assert dialog.status_label.text() == ("Training needs PyTorch, which is not installed here: pip install "
                                          "'sfcn-viewer[train]' (or pip install torch). Nothing started.")
    assert not (tmp_path / "run").exists()


def test_finetune_on_corrected_shapes_offers_the_new_category_at_once(qtbot, tmp_path, coseg_root):
    """Three COSEG vases in a folder as Add to dataset writes them (labels segment_k, a category the bundled
    model never saw): the dialog, in its fine-tune mode, offers that folder and the window's current model,
    runs `sfcn finetune --shapes` as a process, plots its epochs, and the new model is chosen for Segment
    at once with its new category, which segments a fourth vase in its own label names."""
    from sfcn_core import datasets
    from sfcn_core.labels import read_labels
    from sfcn_core.models import bundled_model_paths
    from sfcn_core.read_mesh import load_mesh

    vases = datasets.discover(coseg_root / "Vases")
    corrected = tmp_path / "corrected"
    for shape in vases[:3]:
        mesh = load_mesh(shape.mesh_path)
        truth = read_labels(shape.label_path, mesh, seg_base=shape.seg_base)
        datasets.add_to_dataset(corrected, mesh, truth.labels, truth.names, "Vases", shape.shape_id)
    settings = settings_file(tmp_path)
    settings.setValue("datasetFolder", str(corrected))  # where the window's Add to dataset wrote last
    window = open_window(qtbot, settings)
    qtbot.waitUntil(lambda: not window.busy("model"), timeout=WAIT_MS)
    psb19 = str(next(p for p in bundled_model_paths() if p.name == "psb19.safetensors"))
    models = window.model_panel.model_combo
    models.setCurrentIndex(models.findData(psb19))  # not the automatic entry, where another model is bundled
    qtbot.waitUntil(lambda: not window.busy("model"), timeout=WAIT_MS)
    dialog = window.open_training()
    assert dialog.base_edit.text() == psb19 and not dialog.base_edit.isEnabled()
    dialog.set_mode("finetune")
    assert dialog.base_edit.isEnabled() and dialog.dataset_edit.text() == str(corrected)
    assert [dialog.category_list.item(i).text() for i in range(dialog.category_list.count())] == ["Vases"]
    dialog.epochs_spin.setValue(4)
    dialog.out_edit.setText(str(tmp_path / "tuned"))
    dialog.extra_edit.setText("--threads 1 --lr 3e-3")
    assert dialog.command()[1:5] == ["-m", "sfcn_core.cli", "finetune", psb19]
    with qtbot.waitSignal(dialog.modelReady, timeout=WAIT_MS) as blocker:
        qtbot.mouseClick(dialog.start_button, QtCore.Qt.LeftButton)
    model = Path(blocker.args[0])
    assert model == tmp_path / "tuned" / "model.safetensors" and model.exists() and dialog.state == "finished"
    epochs = [r for r in dialog.records if r.get("event") == "epoch"]
    assert len(epochs) == 2 * 4  # two members, four epochs each
    assert dialog.loss_plot.series["loss"] == [(float(k + 1), r["loss"]) for k, r in enumerate(epochs)]
    assert dialog.accuracy_plot.series["train"][-1][1] == epochs[-1]["train_accuracy"] > 0.5
    assert window.model_panel.model_combo.currentData() == str(model.resolve())
    qtbot.waitUntil(lambda: not window.busy("model"), timeout=WAIT_MS)
    combo = window.model_panel.category_combo
    assert "Vases" in [combo.itemData(i) for i in range(combo.count())] and combo.count() == 1 + 19 + 1
    window.set_category("Vases")
    window.open_mesh(vases[3].mesh_path)
    wait_idle(qtbot, window)
    window.segment()
    wait_idle(qtbot, window)
    seg = window.document.segmentation
    assert seg is not None and seg.category == "Vases" and seg.label_ids == [94, 95, 96, 97]
    assert window.document.label_names == [f"Vases/segment_{k}" for k in range(4)]
    assert np.unique(seg.predicted).size >= 2  # the head tells parts apart, not one label everywhere
