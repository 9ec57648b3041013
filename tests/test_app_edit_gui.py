"""The edit mode in the real window under Xvfb (pytest-xvfb, pytest-qt): a brush stroke dragged with the
mouse over the 3D view, the edited labels and their accuracy against the ground truth, the constrained
refinement answering from the compute process, Ctrl+Z / Ctrl+Shift+Z, saving, Add to dataset and the
question before a mesh with unsaved edits is closed."""
from __future__ import annotations

import numpy as np
import pytest
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from PySide6 import QtCore, QtWidgets

from app import document as doc
from app.editing import PAINT
from sfcn_core.datasets import discover
from sfcn_core.evaluate import truth_ids
from sfcn_core.labels import read_labels, strip_category
from sfcn_core.resources import resource_path

pytestmark = pytest.mark.gui
SAMPLES = resource_path("samples")


@pytest.fixture
def segmented(qtbot, tmp_path, sample_mesh_path, monkeypatch):
    # pytest-qt closes the window after the test, before fixtures end: should a test fail with edits unsaved,
    # the close is answered Discard rather than waiting for a click (tests patch their own answers)
    monkeypatch.setattr(QtWidgets.QMessageBox, "question", lambda *a, **k: QtWidgets.QMessageBox.Discard)
    w = open_window(qtbot, settings_file(tmp_path))
    assert w.current_model_path(), "no bundled model in resources/models"
    w.open_mesh(sample_mesh_path)
    wait_idle(qtbot, w)
    qtbot.waitUntil(lambda: not w.busy("model"), timeout=WAIT_MS)
    w.segment()
    wait_idle(qtbot, w)
    assert w.document.refined is not None and w.document.ground_truth is not None, w.last_error
    return w


def settle(qtbot, w) -> None:
    qtbot.waitUntil(lambda: w.editor.refinement_settled() and not w.busy(), timeout=WAIT_MS)
    QtWidgets.QApplication.processEvents()


def wrong_visible_face(w):
    """A large visible face the refined labels get wrong, with the label its ground truth names."""
    view = w.viewport
    mesh, d = w.document.mesh, w.document
    width, height = view.plotter.interactor.width(), view.plotter.interactor.height()
    truth = truth_ids(d.ground_truth.labels, d.ground_truth.names, d.label_names, d.category)
    wrong = np.flatnonzero((truth < len(d.label_names)) & (truth >= 0) & (d.refined != truth))
    for face in wrong[np.argsort(-mesh.face_areas[wrong])][:400]:
        x, y = view.face_display_position(int(face))
        if 10 < x < width - 10 and 10 < y < height - 10 and view.pick_display(x, y) == face:
            return int(face), int(truth[face]), (x, height - 1 - y)
    return None


def independent_accuracy(w, labels) -> float:
    """Area-weighted accuracy of edited labels against the ground truth, matched by name by hand."""
    d = w.document
    names = [strip_category(n) for n in d.edited_names]
    truth_names = np.array(d.ground_truth.names + ["<none>"])[d.ground_truth.labels]
    edited_names = np.array(names + ["<unlabelled>"])[labels]
    labelled = d.ground_truth.labels >= 0
    areas = d.mesh.face_areas
    return float(areas[labelled & (truth_names == edited_names)].sum() / areas[labelled].sum())


def test_paint_refine_undo_redo_save_and_dataset(qtbot, segmented, tmp_path, monkeypatch):
    w = segmented
    d = w.document
    assert not w.docks["edit"].isVisible()  # shown by Edit > Edit labels or View > Panels
    w.docks["edit"].show()
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert w.editor.active() and d.current == doc.EDITED
    np.testing.assert_array_equal(d.edited, d.refined)  # starts from the refined labels
    assert d.comparison[doc.EDITED].accuracy == pytest.approx(d.comparison[doc.REFINED].accuracy)
    found = wrong_visible_face(w)
    assert found is not None, "no visible wrongly labelled face"
    face, right, (x, y) = found
    w.edit_panel.choose_label(right)
    assert w.edit_panel.current_label() == right and w.edit_panel.tool() == PAINT
    before = d.edited.copy()
    accuracy_before = d.comparison[doc.EDITED].accuracy

    # a drag with the left button over the face: the brush, not the camera
    camera = w.viewport.plotter.renderer.GetActiveCamera()
    camera_before = (camera.GetPosition(), camera.GetFocalPoint())
    interactor = w.viewport.plotter.interactor
    qtbot.mousePress(interactor, QtCore.Qt.LeftButton, pos=QtCore.QPoint(x, y))
    for dx in (1, 2, 3):
        qtbot.mouseMove(interactor, QtCore.QPoint(x + dx, y))
    qtbot.mouseRelease(interactor, QtCore.Qt.LeftButton, pos=QtCore.QPoint(x + 3, y))
    assert (camera.GetPosition(), camera.GetFocalPoint()) == camera_before
    session = w.editor.session
    painted = np.flatnonzero(session.scribbled >= 0)
    assert face in painted and np.all(session.scribbled[painted] == right)
    assert d.quantities[doc.EDITED].values[face] == right  # shown at once, before any refinement
    settle(qtbot, w)
    after = d.edited.copy()
    assert np.all(after[painted] == right)  # the refinement keeps every painted face
    assert session.refine_request() is None and "refined" in w.edit_panel.status.text()
    accuracy = d.comparison[doc.EDITED].accuracy
    assert accuracy == pytest.approx(independent_accuracy(w, after), abs=1e-12)
    assert accuracy > accuracy_before  # the painted faces were wrong and are right now
    np.testing.assert_array_equal(w.viewport.shown_colours(), w.editor.colours[after])
    assert w.isWindowModified()

    # Ctrl+Z / Ctrl+Shift+Z restore the labels exactly
    w.activateWindow()
    qtbot.waitUntil(w.isActiveWindow)
    qtbot.keyClick(w, QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier)
    np.testing.assert_array_equal(d.edited, before)
    assert d.comparison[doc.EDITED].accuracy == pytest.approx(accuracy_before)
    np.testing.assert_array_equal(w.viewport.shown_colours(), w.editor.colours[before])
    qtbot.keyClick(w, QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier | QtCore.Qt.ShiftModifier)
    settle(qtbot, w)
    np.testing.assert_array_equal(d.edited, after)

    # save: each file reads back as saved
    labels, names = session.saved_labels()
    for name in ("edited.ply", "edited.seg", "edited_labels.txt"):
        assert w.editor.save(tmp_path / name) is not None, w.last_error
        back = read_labels(tmp_path / name, d.mesh)
        np.testing.assert_array_equal(back.labels, labels)
        if not name.endswith(".seg"):
            assert back.names == names
    assert not session.modified and not w.isWindowModified()

    # Add to dataset through its dialog
    dialog = w.editor.dataset_dialog_open()
    dialog.folder_edit.setText(str(tmp_path / "dataset"))
    assert dialog.category_edit.text() == d.category
    qtbot.mouseClick(dialog.buttons.button(QtWidgets.QDialogButtonBox.Ok), QtCore.Qt.LeftButton)
    shapes = discover(tmp_path / "dataset")
    assert [(s.category, s.shape_id) for s in shapes] == [(d.category, "human_9")]
    np.testing.assert_array_equal(read_labels(shapes[0].label_path, d.mesh).labels, labels)

    # unsaved edits: asked before another mesh opens; Cancel keeps them, Discard lets it open
    w.editor.paint(PAINT, [(face, d.mesh.face_centroids[face])], label=(right + 1) % len(d.label_names))
    assert session.modified
    asked = []

    def answer(reply):
        def question(*args, **kwargs):
            asked.append(args[1])
            return reply
        return question

    monkeypatch.setattr(QtWidgets.QMessageBox, "question", answer(QtWidgets.QMessageBox.Cancel))
    assert w.open_mesh(SAMPLES / "plier_214.off") is None
    assert asked == ["Unsaved edits"] and w.editor.session is session
    monkeypatch.setattr(QtWidgets.QMessageBox, "question", answer(QtWidgets.QMessageBox.Discard))
    assert w.open_mesh(SAMPLES / "plier_214.off") is not None
    wait_idle(qtbot, w)
    assert d.mesh.name == "plier_214.off" and w.editor.session is None and doc.EDITED not in d.quantities
    assert not (tmp_path / "human_9_edited.ply").exists()


def test_fill_new_label_merge_and_save_on_close(qtbot, segmented, tmp_path, monkeypatch):
    """A new label filled into a part, merged back, saved by the close question to the file saved last."""
    w = segmented
    d = w.document
    w.edit_action.trigger()  # Edit > Edit labels: the mode, and its panel shown
    assert w.editor.active() and w.docks["edit"].isVisible()
    settle(qtbot, w)
    qtbot.keyClicks(w.edit_panel.name_edit, "elbow")
    qtbot.mouseClick(w.edit_panel.add_button, QtCore.Qt.LeftButton)
    session = w.editor.session
    elbow = session.names.index("elbow")
    assert w.edit_panel.current_label() == elbow and elbow == len(d.label_names)
    head = d.label_names.index(next(n for n in d.label_names if n.endswith("head")))
    face = int(np.flatnonzero(d.edited == head)[0])
    w.edit_panel.set_tool("fill")
    w.editor.press(face, d.mesh.face_centroids[face])
    w.editor.release()
    settle(qtbot, w)
    assert d.edited[face] == elbow and "elbow" in d.edited_names
    assert w.viewport.legend_entries().count("elbow") == 1
    filled = np.flatnonzero(session.scribbled == elbow)
    assert filled.size > 10 and np.all(d.edited[filled] == elbow)
    # the eraser (key X) takes a stroke back: those faces are no longer constraints
    w.activateWindow()
    qtbot.waitUntil(w.isActiveWindow)
    qtbot.keyClick(w, QtCore.Qt.Key_X)
    assert w.edit_panel.tool() == "erase"
    w.editor.paint("erase", [(face, d.mesh.face_centroids[face])])
    settle(qtbot, w)
    assert session.scribbled[face] == -1 and np.count_nonzero(session.scribbled == elbow) < filled.size
    qtbot.keyClick(w, QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier)
    settle(qtbot, w)
    np.testing.assert_array_equal(np.flatnonzero(session.scribbled == elbow), filled)
    path = w.editor.save(tmp_path / "edits_labels.txt")
    assert path is not None, w.last_error
    assert "elbow" in read_labels(path, d.mesh).names
    # merge elbow into the head through the panel
    w.edit_panel.merge_combo.setCurrentIndex(w.edit_panel.merge_combo.findData(head))
    qtbot.mouseClick(w.edit_panel.merge_button, QtCore.Qt.LeftButton)
    settle(qtbot, w)
    assert not np.any(d.edited == elbow) and "elbow" not in [w.edit_panel.label_list.item(i).text()
                                                             for i in range(w.edit_panel.label_list.count())]
    # the compute process lost the segmentation: the refinement fails once, is switched off, painting goes on
    from app import compute

    compute.shared_client().release(d.segmentation.corrector.token)
    other = int(next(i for i in session.visible_ids() if i != head))
    w.editor.paint("paint", [(face, d.mesh.face_centroids[face])], label=other)
    settle(qtbot, w)
    assert "no longer held" in w.last_error and not w.edit_panel.live_check.isChecked()
    assert d.edited[face] == other and w.editor.refinement_settled()
    # leaving the edit mode with unsaved edits asks too: Cancel keeps the mode and its edits
    monkeypatch.setattr(QtWidgets.QMessageBox, "question", lambda *a, **k: QtWidgets.QMessageBox.Cancel)
    w.edit_action.trigger()
    assert w.editor.session is session and w.edit_panel.edit_check.isChecked() and w.edit_action.isChecked()
    monkeypatch.setattr(QtWidgets.QMessageBox, "question", lambda *a, **k: QtWidgets.QMessageBox.Save)
    w.close()
    assert not w.isVisible()
    back = read_labels(path, d.mesh)
    assert "elbow" not in back.names
    np.testing.assert_array_equal(back.labels, session.saved_labels()[0])
