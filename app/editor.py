"""The edit mode's controller: joins an `app.editing.EditSession` to the document (the EDITED quantity and
its accuracy), the 3D view's brush (`Viewport.paintPressed` / `paintMoved` / `paintReleased`), the Edit
panel (`app.editpanel`), the constrained refinement in the compute process and the files it writes.

The GUI thread does only the cheap part of a dab (a KD-tree ball, a few hundred faces recoloured); the
refinement runs in the compute process as a job of kind "correct", one at a time: a stroke while one runs
only marks that another is wanted, and when it ends the latest scribbles are sent (older ones never are).
An answer is tagged with the session and step it was made for (`EditSession.apply_refined`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtWidgets

from sfcn_core.errors import SFCNError

from . import document as doc
from . import tasks
from .editing import FILL, EditError, EditSession, extend_colours, save_edited
from .editpanel import AddToDatasetDialog

SAVE_FILTERS = {
    "ply": "Labelled PLY (*.ply)",
    "seg": "Segmentation, one label per face (*.seg)",
    "labels.txt": "PSB label file (*_labels.txt)",
}
SOURCES = ((doc.REFINED, "refined labels"), (doc.PREDICTED, "predicted labels"),
           (doc.GROUND_TRUTH, "ground truth"))


class EditController(QtCore.QObject):
    """The edit mode of one window. ``error(title, message)``: something failed; ``changed()``: the
    session, its undo state or its modified flag changed (the window updates its actions)."""

    error = QtCore.Signal(str, str)
    changed = QtCore.Signal()
    message = QtCore.Signal(str)

    def __init__(self, document, viewport, panel, runner, smoothness, settings: QtCore.QSettings, parent=None):
        super().__init__(parent)
        self.document, self.viewport, self.panel, self.runner = document, viewport, panel, runner
        self.settings = settings  # remembers the dataset folder
        self.smoothness = smoothness  # () -> the graph cut's smoothness (the model panel's slider)
        self.session: EditSession | None = None
        self.corrector = None  # `compute.RemoteCorrector` of the segmentation the session started from
        self.colours = np.zeros((0, 3), np.uint8)
        self.save_path: str | None = None
        self.dataset_dialog: AddToDatasetDialog | None = None
        self.save_dialog: QtWidgets.QFileDialog | None = None
        self.refine_seconds = 0.0
        self._pending = False
        self._painting_tool: str | None = None
        self._last_point = None  # the open stroke's last dab (3,), so a fast drag paints the way between
        p = panel
        p.edit_check.toggled.connect(self.set_active)
        p.undo_button.clicked.connect(self.undo)
        p.redo_button.clicked.connect(self.redo)
        p.add_button.clicked.connect(lambda: self._name_action(self.add_label))
        p.name_edit.returnPressed.connect(lambda: self._name_action(self.add_label))
        p.rename_button.clicked.connect(lambda: self._name_action(self.rename_label))
        p.merge_button.clicked.connect(self._merge_clicked)
        p.live_check.toggled.connect(lambda on: on and self._request_refinement())
        p.save_button.clicked.connect(self.save_dialog_open)
        p.dataset_button.clicked.connect(self.dataset_dialog_open)
        viewport.paintPressed.connect(self.press)
        viewport.paintMoved.connect(self.move)
        viewport.paintReleased.connect(self.release)
        document.meshChanged.connect(self._on_mesh_changed)
        document.quantitiesChanged.connect(self._fill_sources)
        document.segmentationChanged.connect(self._on_segmentation_changed)

    # -- the mode --------------------------------------------------------------------------
    def active(self) -> bool:
        return self.session is not None

    def _fill_sources(self) -> None:
        if self.session is None:
            q = self.document.quantities
            self.panel.set_sources([(name, text) for name, text in SOURCES if name in q] + [("", "no labels")])

    def set_active(self, on: bool) -> bool:
        """Start the edit mode from the panel's source (refined, predicted or ground truth, else unlabelled)
        or end it (asking first when there are unsaved edits). Returns whether the mode is now ``on``."""
        if on == self.active():
            return True
        if on:
            ok = self.start(self.panel.source())
        else:
            ok = self.confirm_discard()
            if ok:
                self.stop()
        self.panel.edit_check.blockSignals(True)
        self.panel.edit_check.setChecked(self.active())
        self.panel.edit_check.blockSignals(False)
        self.changed.emit()  # the window's Edit action follows, also when leaving was cancelled
        return ok

    def start(self, source: str) -> bool:
        """A new session from the quantity ``source`` (REFINED / PREDICTED: refinable with the segmentation's
        probabilities; GROUND_TRUTH; "" unlabelled, no names). False when there is no mesh."""
        d = self.document
        if d.mesh is None:
            return False
        q = d.quantities.get(source) if source else None
        if q is None:
            source = ""
        refinable = source in (doc.REFINED, doc.PREDICTED) and getattr(d.segmentation, "corrector", None) is not None
        if q is None:
            base, names, colours = np.full(d.mesh.n_faces, -1, np.int64), [], np.zeros((0, 3), np.uint8)
        else:
            base, names = q.values, list(q.label_names)
            colours = q.colours if q.colours is not None else extend_colours(np.zeros((0, 3), np.uint8), len(names))
        category = d.category if source != doc.GROUND_TRUTH else None
        self.session = EditSession(d.mesh, base, names, refinable=refinable, category=category, source=source)
        self.corrector = d.segmentation.corrector if refinable else None
        self.colours = np.asarray(colours, np.uint8)
        self.save_path = None
        self._pending = False
        self.panel.set_active(True)
        self.panel.live_check.setEnabled(refinable)
        self.panel.status.setText("" if refinable else "painted faces take the painted label (no segmentation "
                                  "to refine with)")
        self.viewport.set_painting(True)
        self.runner.start("edit prepare", tasks.prepare_edit, self.session)  # the brush's KD-tree, off the GUI
        self._push(full=True)
        d.set_current(doc.EDITED)
        self._fill_palette()
        return True

    def stop(self) -> None:
        """End the mode: the edited quantity goes, the view turns the camera again."""
        self.session = None
        self.corrector = None
        self._pending = False
        self.viewport.set_painting(False)
        self.panel.set_active(False)
        self.panel.status.setText("")
        if self.document.edited is not None:
            self.document.set_edited(None)
        self._fill_sources()
        self.changed.emit()

    def _on_mesh_changed(self) -> None:
        if self.session is not None:  # the window asked before another mesh was opened
            self.stop()
            self.panel.edit_check.setChecked(False)
        self._fill_sources()

    def _on_segmentation_changed(self) -> None:
        """Segment ran again while editing: the session's labels stay, refined no more (its segmentation is
        gone from the compute process)."""
        if self.session is not None and self.corrector is not None \
                and getattr(self.document.segmentation, "corrector", None) is not self.corrector:
            self.corrector = None
            self.session.refinable = False
            self.panel.live_check.setEnabled(False)
            self.panel.status.setText("a new segmentation: the edits are no longer refined")

    # -- what is shown ---------------------------------------------------------------------
    def _display_names(self) -> list[str]:
        return [self.session.label_name(i) for i in range(len(self.session.names))]

    def _push(self, changed: np.ndarray | None = None, full: bool = False) -> None:
        """The session's labels into the document (and the view: only the ``changed`` faces recoloured when
        the legend stays)."""
        s = self.session
        if len(self.colours) < len(s.names):
            self.colours = extend_colours(self.colours, len(s.names))
        before = self.document.quantities.get(doc.EDITED)
        self.document.set_edited(s.labels.copy(), self._display_names(), self.colours,
                                 refresh_view=full or changed is None)
        q = self.document.quantities[doc.EDITED]
        if not full and changed is not None and self.document.current == doc.EDITED:
            if before is None or not self.viewport.update_labels(q, changed):
                self.viewport.show_quantity(q)
        self.changed.emit()

    def _fill_palette(self) -> None:
        s = self.session
        ids = s.visible_ids()
        current = self.panel.current_label()
        self.panel.set_labels(ids, [s.label_name(i) for i in ids], self.colours, current)
        self.panel.undo_button.setEnabled(s.can_undo())
        self.panel.redo_button.setEnabled(s.can_redo())

    def _after_step(self, changed=None) -> None:
        self._push(changed)
        self._fill_palette()
        self._request_refinement()

    # -- the brush -------------------------------------------------------------------------
    def brush_radius(self) -> float:
        """The brush radius in world units: the panel's fraction of the bounding-box diagonal."""
        return self.panel.radius_fraction() * self.session.diagonal

    def press(self, face: int, point) -> None:
        """The left button went down on ``face`` at ``point`` (3,) (face -1: off the surface)."""
        s = self.session
        if s is None:
            return
        tool, label = self.panel.tool(), self.panel.current_label()
        try:
            if tool == FILL:
                if face >= 0:
                    step = s.fill(face, label)
                    if step is not None:
                        self._after_step(step.labels.faces)
                return
            s.begin_stroke(tool, label)
        except EditError as exc:
            self.message.emit(str(exc))
            return
        self._painting_tool = tool
        self._last_point = None
        self.move(face, point)

    def move(self, face: int, point) -> None:
        """A dab of the open stroke at ``point``."""
        s = self.session
        if s is None or self._painting_tool is None or face < 0 or point is None:
            return
        last, self._last_point = self._last_point, point
        radius = self.brush_radius()
        faces = s.brush_faces(point, radius, face) if last is None else s.brush_path(last, point, radius, face)
        changed = s.stroke(faces)
        if changed.size:
            self._push(changed)
            self._request_refinement()

    def stroke_open(self) -> bool:
        """A brush or eraser stroke is being dragged."""
        return self._painting_tool is not None

    def release(self) -> None:
        s = self.session
        if s is None or self._painting_tool is None:
            return
        self._painting_tool = None
        s.end_stroke()
        self._fill_palette()
        self.changed.emit()
        self._request_refinement()

    def paint(self, tool: str, faces_and_points, label: int | None = None) -> None:
        """One stroke of ``tool`` through [(face, point (3,)), ...], as the view's brush sends it (scripts)."""
        if label is not None:
            self.panel.choose_label(label)
        self.panel.set_tool(tool)
        faces_and_points = list(faces_and_points)
        self.press(*faces_and_points[0])
        for face, point in faces_and_points[1:]:
            self.move(face, point)
        self.release()

    # -- undo, redo, names -----------------------------------------------------------------
    def undo(self) -> None:
        if self.session is not None and self.session.undo() is not None:
            self._after_step(None)

    def redo(self) -> None:
        if self.session is not None and self.session.redo() is not None:
            self._after_step(None)

    def add_label(self, name: str) -> int:
        label = self.session.add_label(name)
        self._after_step(None)
        self.panel.choose_label(label)
        return label

    def rename_label(self, name: str, label: int | None = None) -> None:
        label = self.panel.current_label() if label is None else label
        self.session.rename_label(label, name)
        self._after_step(None)

    def merge_labels(self, source: int, target: int) -> None:
        self.session.merge_labels(source, target)
        self._after_step(None)
        self.panel.choose_label(target)

    def _name_action(self, action) -> None:
        if self.session is None:
            return
        try:
            action(self.panel.name_edit.text())
        except EditError as exc:
            self.error.emit("Cannot change the labels", str(exc))
            return
        self.panel.name_edit.clear()

    def _merge_clicked(self) -> None:
        target = self.panel.merge_combo.currentData()
        if self.session is None or target is None:
            return
        try:
            self.merge_labels(self.panel.current_label(), int(target))
        except EditError as exc:
            self.error.emit("Cannot merge the labels", str(exc))

    # -- refinement ------------------------------------------------------------------------
    def refinement_settled(self) -> bool:
        """No refinement running or wanted (for tests and scripts)."""
        s = self.session
        wanted = s is not None and self.live() and s.refine_request() is not None
        return not self.runner.busy("correct") and not self._pending and not wanted

    def live(self) -> bool:
        return self.session is not None and self.corrector is not None and self.panel.live_check.isChecked()

    def _request_refinement(self) -> None:
        if not self.live():
            return
        if self.runner.busy("correct") or self.runner.busy("segment"):
            self._pending = True  # the latest scribbles go when the running request ends
            return
        request = self.session.refine_request()
        self._pending = False
        if request is None:
            return
        job = self.runner.start("correct", tasks.correct, self.corrector, request, self.smoothness(),
                                tag=self.session, on_success=self._on_refined, on_failure=self._on_refine_failed)
        if job is not None:
            job.done.connect(self._after_refinement)
            self.panel.status.setText("refining…")

    def _on_refined(self, session, result) -> None:
        request, labels, seconds = result
        if session is not self.session:
            return  # a session that ended meanwhile
        changed = session.apply_refined(request, labels)
        self.refine_seconds = seconds
        self.panel.status.setText(f"refined in {seconds:.2f} s")
        if changed is not None and changed.size:
            self._push(changed)

    def _on_refine_failed(self, session, message) -> None:
        if session is self.session:
            self.panel.live_check.setChecked(False)  # no loop of failures: the user switches it on again
            self.panel.status.setText("refinement failed: painting only")
            self.error.emit("Refinement failed", message)

    def _after_refinement(self) -> None:
        if self._pending or (self.session is not None and self.session.refine_request() is not None):
            self._pending = False
            QtCore.QTimer.singleShot(0, self._request_refinement)

    # -- files -----------------------------------------------------------------------------
    def save(self, path) -> Path | None:
        """Write the edited labels to ``path`` (`save_edited`); a failure is shown and gives None."""
        try:
            path = save_edited(self.session, path)
        except (SFCNError, ValueError, OSError) as exc:
            self.error.emit("Save failed", str(exc))
            return None
        self.save_path = str(path)
        self.session.mark_saved()
        self.changed.emit()
        self.message.emit(f"wrote {path}")
        return path

    def default_save_path(self, kind: str = "ply") -> str:
        mesh = self.document.mesh
        stem = Path(mesh.path).stem if mesh.path else "mesh"
        name = {"ply": f"{stem}_edited.ply", "seg": f"{stem}_edited.seg", "labels.txt": f"{stem}_labels.txt"}[kind]
        return str(Path(mesh.path).with_name(name)) if mesh.path else name

    def save_dialog_open(self) -> QtWidgets.QFileDialog | None:
        """A save dialog (not blocking): labelled PLY, .seg or PSB _labels.txt."""
        if self.session is None:
            return None
        if self.save_dialog is not None:
            self.save_dialog.deleteLater()
        dialog = QtWidgets.QFileDialog(self.panel.window(), "Save edited labels", self.save_path
                                       or self.default_save_path())
        dialog.setAcceptMode(QtWidgets.QFileDialog.AcceptSave)
        dialog.setNameFilters(list(SAVE_FILTERS.values()))
        dialog.fileSelected.connect(self._save_chosen)
        dialog.setWindowModality(QtCore.Qt.WindowModal)
        dialog.open()
        self.save_dialog = dialog
        return dialog

    def _save_chosen(self, path: str) -> None:
        chosen_filter = self.save_dialog.selectedNameFilter() if self.save_dialog is not None else ""
        chosen = next((k for k, f in SAVE_FILTERS.items() if f == chosen_filter), "ply")
        name = path.lower()
        if not (name.endswith("_labels.txt") or name.endswith(".ply") or name.endswith(".seg")):
            path = path + ("_labels.txt" if chosen == "labels.txt" else f".{chosen}")
        self.save(path)

    def confirm_discard(self) -> bool:
        """True when the session may end: no unsaved edits, or the user saved (to the last file saved, else
        the default PLY beside the mesh) or discarded them; False when they cancelled."""
        s = self.session
        if s is None or not s.modified:
            return True
        box = QtWidgets.QMessageBox
        answer = box.question(self.panel.window(), "Unsaved edits",
                              "The edited labels have changes that are not saved. Save them?",
                              box.Save | box.Discard | box.Cancel, box.Save)
        if answer == box.Cancel:
            return False
        if answer == box.Save:
            return self.save(self.save_path or self.default_save_path()) is not None
        return True

    def add_to_dataset(self, root, category: str, shape_id: str | None = None, overwrite: bool = False):
        """`sfcn_core.datasets.add_to_dataset` of the mesh and its saved labels; raises its errors."""
        from sfcn_core.datasets import add_to_dataset

        labels, names = self.session.saved_labels()
        paths = add_to_dataset(root, self.document.mesh, labels, names, category, shape_id, overwrite=overwrite)
        self.message.emit(f"added {paths[0]} and {paths[1].name}")
        return paths

    def dataset_dialog_open(self) -> AddToDatasetDialog | None:
        """The Add-to-dataset dialog (not blocking); OK writes, asking before replacing a shape."""
        if self.session is None:
            return None
        from sfcn_core.datasets import free_shape_id

        mesh = self.document.mesh
        folder = str(self.settings.value("datasetFolder", "") or "")
        category = self.session.category or (self.document.category or "")
        stem = Path(mesh.path).stem if mesh.path else "shape"
        shape_id = stem
        if folder and category:
            try:
                shape_id = free_shape_id(folder, category, stem)
            except SFCNError:
                pass
        if self.dataset_dialog is not None:
            self.dataset_dialog.deleteLater()
        dialog = AddToDatasetDialog(self.panel.window(), folder, category, shape_id)
        dialog.accepted.connect(lambda: self._dataset_chosen(dialog))
        dialog.setWindowModality(QtCore.Qt.WindowModal)
        dialog.open()
        self.dataset_dialog = dialog
        return dialog

    def _dataset_chosen(self, dialog: AddToDatasetDialog) -> None:
        from sfcn_core.datasets import DatasetError, shape_paths

        folder, category, shape_id = dialog.values()
        if not folder:
            self.error.emit("Add to dataset failed", "choose a dataset folder")
            return
        overwrite = False
        try:
            if any(p.exists() for p in shape_paths(folder, category, shape_id)):
                box = QtWidgets.QMessageBox
                answer = box.question(self.panel.window(), "Replace shape?",
                                      f"{category}/{shape_id} is already in {folder}. Replace it?",
                                      box.Yes | box.No, box.No)
                if answer != box.Yes:
                    return
                overwrite = True
            self.add_to_dataset(folder, category, shape_id, overwrite=overwrite)
        except (DatasetError, SFCNError, OSError) as exc:
            self.error.emit("Add to dataset failed", str(exc))
            return
        self.settings.setValue("datasetFolder", folder)
