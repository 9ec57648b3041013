"""The main window: the composition of the menus, the 3D view (and the side-by-side ground-truth view), the
side panels and the status line with the parts that do the work: the job runner (`app.jobs`), the model
chooser (`app.chooser`), the graph-cut re-runs (`app.refine`) and the export functions (`app.export`)."""
from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from sfcn_core import __version__
from sfcn_core.errors import SFCNError
from sfcn_core.resources import resource_path

from . import document as doc
from . import layout, tasks
from .category_prompt import CategoryPrompt, scores_text
from .chooser import ModelChooser
from .colour_panel import ColourController, ColourPanel
from .colouring import ColouringStore
from .editor import EditController
from .editpanel import EditPanel
from .export import FILTERS, LABEL_KINDS, export_labels, export_png, kind_for
from .jobs import JobRunner
from .panels import DisplayPanel, GroundTruthPanel, ModelPanel, PickPanel
from .refine import RefineController
from .view_options import ViewOptions
from .viewport import Viewport
from .workers import Job, gui_thread_collector

SAMPLE = resource_path("samples", "human_9.off")
ICON = resource_path("icons", "sfcn.svg")
MESH_FILTER = "Meshes (*.off *.obj *.ply *.stl *.glb *.gltf);;All files (*)"
LABEL_FILTER = "Label files (*_labels.txt *.txt *.seg *.eseg *.ply);;All files (*)"
MODEL_FILTER = "SFCN models (*.safetensors);;All files (*)"
MAX_RECENT = 10
CLOSE_WAIT_S = 1.0  # closing: how long the compute process has to answer a cancel before it is stopped

ABOUT = """<h3>SFCN Viewer</h3>
<p>Segments triangle meshes into labelled parts with a Shape Fully Convolutional Network.</p>
<p><b>Method:</b> T. Zhang, <i>An Implementation of Fully Convolutional Network for Surface Mesh
Segmentation</i>, MS thesis, University of Wisconsin-Milwaukee, 2019; after P. Wang et al., <i>3D Shape
Segmentation via Shape Fully Convolutional Networks</i>, Computers &amp; Graphics, 2018.</p>
<p><b>Data:</b> X. Chen, A. Golovinskiy, T. Funkhouser, <i>A Benchmark for 3D Mesh Segmentation</i>,
ACM Trans. Graphics (SIGGRAPH) 28(3), 2009 (the Princeton Segmentation Benchmark); labels from
E. Kalogerakis, A. Hertzmann, K. Singh, <i>Learning 3D Mesh Segmentation and Labeling</i>, ACM Trans.
Graphics (SIGGRAPH) 29(3), 2010. COSEG: Y. Wang et al., <i>Active Co-Analysis of a Set of Shapes</i>, ACM
Trans. Graphics (SIGGRAPH Asia) 2012, as simplified and split by R. Hanocka et al., <i>MeshCNN: A Network
with an Edge</i>, ACM Trans. Graphics (SIGGRAPH) 2019.</p>
<p>Built with PySide6, VTK/PyVista, PyTorch, trimesh, SciPy and PyMaxflow.</p>"""


def versions() -> str:
    """What runs the viewer, in one line: the system, Python, Qt, VTK and NumPy versions."""
    import platform

    import numpy
    from vtkmodules.vtkCommonCore import vtkVersion

    return (f"{platform.system()}, Python {platform.python_version()}, Qt {QtCore.qVersion()}, "
            f"VTK {vtkVersion.GetVTKVersion()}, NumPy {numpy.__version__}")


class MainWindow(QtWidgets.QMainWindow):
    """The viewer. ``settings``: where recent files live (tests pass a temporary INI file)."""

    meshLoaded = QtCore.Signal(str)
    segmentFinished = QtCore.Signal(str)  # "succeeded" | "failed" | "cancelled"
    export_kind = "ply"  # the label format last chosen in the export dialog, offered first next time
    export_file_dialog: QtWidgets.QFileDialog | None = None  # the latest export dialog (tests drive it)

    def __init__(self, settings: QtCore.QSettings | None = None, parent=None):
        super().__init__(parent)
        gui_thread_collector.acquire()  # released when the window closes (closeEvent)
        self._holds_collector = True
        self.settings = settings if settings is not None else QtCore.QSettings("sfcn", "sfcn-viewer")
        self.document = doc.Document(self)
        self.setWindowTitle("SFCN Viewer")
        if ICON.exists():
            self.setWindowIcon(QtGui.QIcon(str(ICON)))
        self.setAcceptDrops(True)
        self.resize(1400, 880)
        self.last_error = ""  # the latest message shown in an error dialog
        self.error_box: QtWidgets.QMessageBox | None = None  # the latest error dialog still open
        self.error_boxes: list[QtWidgets.QMessageBox] = []  # every one still open, oldest first
        self.stage_seconds: dict[str, float] = {}

        # views: the ground-truth view (left, made on first use) and the main view
        self.viewport = Viewport(self)
        self.compare_viewport: Viewport | None = None
        self.splitter = QtWidgets.QSplitter(QtCore.Qt.Horizontal)
        self.splitter.addWidget(self.viewport)
        self.setCentralWidget(self.splitter)

        # side panels
        self.model_panel = ModelPanel()
        self.display_panel = DisplayPanel()
        self.colour_panel = ColourPanel()
        self.pick_panel = PickPanel()
        self.truth_panel = GroundTruthPanel()
        self.edit_panel = EditPanel()
        self.category_prompt = CategoryPrompt()  # asks when the automatic category is a guess
        self.model_panel.setTitle("")  # the dock's title says it
        segment_side = QtWidgets.QWidget()  # the Segment dock: the model panel and, under it, the prompt
        segment_layout = QtWidgets.QVBoxLayout(segment_side)
        segment_layout.setContentsMargins(0, 0, 0, 0)
        segment_layout.addWidget(self.model_panel)
        segment_layout.addWidget(self.category_prompt)
        segment_layout.addStretch(1)
        self.docks = layout.dock_panels(self, [
            ("model", "Segment", segment_side), ("display", "Display", self.display_panel),
            ("colours", "Colours", self.colour_panel), ("pick", "Picked face", self.pick_panel),
            ("truth", "Ground truth", self.truth_panel), ("edit", "Edit labels", self.edit_panel)],
            fitted=("model", "display"))
        self.docks["edit"].hide()  # until Edit > Edit labels (or View > Panels) shows it
        # the colour controls serve scalar quantities, the picked face every quantity: one place, two tabs,
        # so neither is squeezed in a window of ordinary height (`_raise_tab` brings the one in use forward)
        self.tabifyDockWidget(self.docks["colours"], self.docks["pick"])
        self.docks["pick"].raise_()

        # status line
        self.mesh_status = QtWidgets.QLabel("no mesh")
        self.times_status = QtWidgets.QLabel("")
        self.cut_status = QtWidgets.QLabel("")  # the refined labels shown are stale: a cut runs or waits
        self.cut_status.setStyleSheet("color: #b36b00; font-weight: bold")
        self.statusBar().addPermanentWidget(self.cut_status)
        self.statusBar().addPermanentWidget(self.times_status)
        self.statusBar().addPermanentWidget(self.mesh_status)
        self.statusBar().messageChanged.connect(self._make_room_for_message)

        # the parts that do the work
        self.runner = JobRunner(self)
        self.chooser = ModelChooser(self.model_panel, self.settings, self.runner, self)
        self.category_prompt.chosen.connect(self._segment_as)
        self.meshLoaded.connect(lambda _path: self.category_prompt.hide())
        self.refine = RefineController(self.document, self.model_panel, self.runner, self)
        self.colours = ColourController(self.colour_panel, ColouringStore(self.settings), self.viewport, self)
        self.editor = EditController(self.document, self.viewport, self.edit_panel, self.runner,
                                     self.model_panel.smoothness, self.settings, self)

        self._make_actions()
        self._connect()
        self.chooser.fill()
        self._update_enabled()
        layout.restore_layout(self, self.settings)  # where the user left the window, docks, toolbar
        if self.current_model_path():  # start the compute process while the user looks at the mesh
            QtCore.QTimer.singleShot(0, self._start_compute)

    def _start_compute(self) -> None:
        """Start and warm the compute process off the GUI thread (starting a process costs a few hundred ms);
        a failure here shows at Segment."""
        from . import compute

        client = compute.shared_client()
        if not client.is_alive() and not self.busy("compute"):
            self.runner.start("compute", tasks.warm_up, client)

    # -- construction ----------------------------------------------------------------------
    def _action(self, text, slot, shortcut=None, checkable=False, tip=None):
        action = layout.window_action(self, text, shortcut, checkable, tip)
        action.triggered.connect(slot)
        return action

    def _make_actions(self) -> None:
        a = self._action
        self.open_action = a("&Open mesh…", lambda: self.open_dialog(), QtGui.QKeySequence.Open)
        self.truth_action = a("Load &ground truth…", lambda: self.ground_truth_dialog(), "Ctrl+G")
        self.model_action = a("Load &model…", lambda: self.model_dialog(), "Ctrl+M")
        self.export_action = a("&Export labels…", lambda: self.export_dialog(self.export_kind), "Ctrl+E",
                               tip="The shown labels as PLY, VTK .vtp, OBJ or .seg")
        self.screenshot_action = a("Save screens&hot…", lambda: self.export_dialog("png"), "Ctrl+Shift+S")
        self.capture_action = a("Screenshot &options…", self.capture_dialog, "Ctrl+Alt+S",
                                tip="Resolution, background, legend; save or copy to the clipboard")
        self.quit_action = a("&Quit", self.close, QtGui.QKeySequence.Quit)
        self.segment_action = a("&Segment", self.segment, "Ctrl+R")
        self.cancel_action = a("&Cancel", self.cancel_segment, "Esc")
        self.graphcut_action = a("&Graph cut", lambda on: self.model_panel.graphcut_check.setChecked(on), "G",
                                 checkable=True)
        self.graphcut_action.setChecked(True)
        self.train_action = a("&Train a model…", self.open_training, "Ctrl+T")
        self.keep_action = a("&Keep labels for comparison", self.keep_labels, "Ctrl+K",
                             tip="A copy of the shown labels that later Segments leave alone, to compare side by "
                                 "side with another model's or category's")
        self.reset_action = a("&Reset camera", self.viewport_reset, "R")
        self.edges_action = a("Show &edges", lambda on: self.display_panel.edges_check.setChecked(on), "E",
                              checkable=True)
        self.surface_action = a("S&urface", lambda: self.set_wireframe(False), "S", checkable=True,
                                tip="Draw the surface (VTK's s key)")
        self.wireframe_action = a("&Wireframe", lambda: self.set_wireframe(True), "W", checkable=True,
                                  tip="Draw the triangles' edges only (VTK's w key)")
        representation = QtGui.QActionGroup(self)
        for action in (self.surface_action, self.wireframe_action):
            representation.addAction(action)
        self.surface_action.setChecked(True)
        self.compare_action = a("Side &by side", lambda on: self.display_panel.compare_check.setChecked(on), "Ctrl+D",
                                checkable=True, tip="The ground truth, or the quantity Display > Left names, left")
        self.next_action = a("&Next quantity", lambda: self.step_quantity(1), "]")
        self.prev_action = a("&Previous quantity", lambda: self.step_quantity(-1), "[")
        self.about_action = a("&About SFCN Viewer", self.about)
        self.controls_action = a("&Controls", self.show_controls, QtGui.QKeySequence.HelpContents,
                                 tip="Every mouse and key control")
        self.view_options = ViewOptions(self.settings, self.views, self)
        self.edit_action = a("&Edit labels", lambda on: self.edit_panel.edit_check.setChecked(on), "Ctrl+Shift+E",
                             checkable=True, tip="Paint, fill and erase labels on the surface")
        self.undo_action = a("&Undo", self.editor.undo, QtGui.QKeySequence.Undo)
        self.redo_action = a("&Redo", self.editor.redo, "Ctrl+Shift+Z")
        self.save_edits_action = a("&Save edited labels…", self.editor.save_dialog_open, "Ctrl+Shift+L",
                                   tip="Labelled PLY, .seg or PSB _labels.txt")
        self.dataset_action = a("&Add to dataset…", self.editor.dataset_dialog_open,
                                tip="The mesh and its edited labels into a dataset folder for Train")
        # the edit tools (enabled in the edit mode only, so their keys mean nothing else then)
        self.tool_actions = {tool: a(text, lambda _=False, t=tool: self.edit_panel.set_tool(t), key)
                             for tool, text, key in (("paint", "&Brush", "B"), ("fill", "&Fill", "F"),
                                                     ("erase", "E&raser", "X"))}

        menu = self.menuBar()
        file_menu = menu.addMenu("&File")
        file_menu.addAction(self.open_action)
        self.recent_menu = file_menu.addMenu("Open &recent")
        self.recent_menu.aboutToShow.connect(self._fill_recent)  # files deleted since go from the list
        file_menu.addSeparator()
        for action in (self.truth_action, self.model_action):
            file_menu.addAction(action)
        file_menu.addSeparator()
        for action in (self.export_action, self.screenshot_action, self.capture_action):
            file_menu.addAction(action)
        file_menu.addSeparator()
        file_menu.addAction(self.quit_action)
        edit_menu = menu.addMenu("&Edit")
        for action in (self.undo_action, self.redo_action, self.edit_action, *self.tool_actions.values(),
                       self.save_edits_action, self.dataset_action):
            edit_menu.addAction(action)
        seg_menu = menu.addMenu("&Segment")
        for action in (self.segment_action, self.cancel_action, self.graphcut_action, self.keep_action,
                       self.train_action):
            seg_menu.addAction(action)
        view_menu = menu.addMenu("&View")
        for action in (self.reset_action, self.edges_action, self.surface_action, self.wireframe_action,
                       self.compare_action, self.next_action, self.prev_action):
            view_menu.addAction(action)
        panels_menu = view_menu.addMenu("&Panels")
        for dock in self.docks.values():
            panels_menu.addAction(dock.toggleViewAction())
        self.toolbar = layout.make_toolbar(self, [
            self.open_action, None, self.segment_action, self.cancel_action, None, self.reset_action,
            self.edges_action, self.compare_action, None, self.capture_action, self.controls_action])
        panels_menu.addAction(self.toolbar.toggleViewAction())
        self.view_options.add_to(view_menu)
        self.view_options.apply(self.viewport)
        help_menu = menu.addMenu("&Help")
        help_menu.addAction(self.controls_action)
        help_menu.addAction(self.about_action)
        self._fill_recent()

    def _connect(self) -> None:
        d = self.document
        d.meshChanged.connect(self._on_mesh_changed)
        d.quantitiesChanged.connect(lambda: self.display_panel.set_quantities(d))
        d.currentChanged.connect(self._on_current_changed)
        d.pickedChanged.connect(self._on_picked)
        d.comparisonChanged.connect(lambda: self.truth_panel.show_comparison(d))
        d.segmentationChanged.connect(lambda: self.pick_panel.show_face(d, d.picked))
        d.quantitiesChanged.connect(lambda: self.pick_panel.show_face(d, d.picked))  # every quantity's value
        d.segmentationChanged.connect(self._update_enabled)
        d.groundTruthChanged.connect(self._update_enabled)
        self.viewport.facePicked.connect(d.set_picked)
        self.viewport.filesDropped.connect(self.open_dropped)
        mp = self.model_panel
        mp.segment_button.clicked.connect(self.segment)
        mp.cancel_button.clicked.connect(self.cancel_segment)
        mp.load_model_button.clicked.connect(lambda: self.model_dialog())
        mp.graphcut_check.toggled.connect(self.graphcut_action.setChecked)
        self.runner.changed.connect(self._update_enabled)
        self.chooser.modelReady.connect(self._on_model_ready)
        self.chooser.error.connect(self.show_error)
        self.refine.refined.connect(self._on_refined)
        self.refine.error.connect(self.show_error)
        self.refine.stateChanged.connect(self._show_cut_state)
        d.currentChanged.connect(self._show_cut_state)
        dp = self.display_panel
        dp.quantity_combo.currentIndexChanged.connect(self._on_quantity_chosen)
        dp.edges_check.toggled.connect(self._on_edges)
        dp.compare_check.toggled.connect(self.set_side_by_side)
        dp.compare_combo.currentIndexChanged.connect(lambda _index: self._refresh_compare())
        self.colour_panel.colouringChanged.connect(lambda *_: self._refresh_compare())  # the left view's too
        dp.reset_button.clicked.connect(self.viewport_reset)
        self.truth_panel.load_button.clicked.connect(lambda: self.ground_truth_dialog())
        self.editor.error.connect(self.show_error)
        self.editor.message.connect(lambda text: self.statusBar().showMessage(text, 5000))
        self.editor.changed.connect(self._update_enabled)
        # after the controller's own slot: the mode may have stayed on (leaving was cancelled)
        self.edit_panel.edit_check.toggled.connect(lambda _on: self.edit_action.setChecked(self.editor.active()))
        self.edit_action.triggered.connect(lambda on: on and self._show_dock("edit"))

    def _show_dock(self, name: str) -> None:
        self.docks[name].show()
        self.docks[name].raise_()

    # -- jobs ------------------------------------------------------------------------------
    def busy(self, kind: str | None = None) -> bool:
        """A job of ``kind`` ("load", "model", "segment", "refine", ...; any when None) is running."""
        return self.runner.busy(kind)

    def _update_enabled(self, *_):
        has_mesh = self.document.mesh is not None
        running = self.busy("segment")
        self.model_panel.set_running(running)
        if not running and self.model_panel.progress.format() == "starting…":
            self.model_panel.show_state("idle")
        can_run = has_mesh and not running and self.current_model_path() is not None
        self.segment_action.setEnabled(can_run)
        self.model_panel.segment_button.setEnabled(can_run)
        cancellable = running or self.busy("refine")  # Cancel stops a graph cut too
        self.cancel_action.setEnabled(cancellable)
        self.model_panel.cancel_button.setEnabled(cancellable)
        labels = self.document.shown_labels() is not None
        self.export_action.setEnabled(labels)
        self.keep_action.setEnabled(labels)
        self.screenshot_action.setEnabled(has_mesh)
        self.capture_action.setEnabled(has_mesh)
        self.truth_action.setEnabled(has_mesh)
        self.truth_panel.load_button.setEnabled(has_mesh)
        session = self.editor.session
        self.edit_action.setEnabled(has_mesh)
        self.edit_action.setChecked(session is not None)  # also when leaving was cancelled
        self.edit_panel.edit_check.setEnabled(has_mesh)
        self.undo_action.setEnabled(session is not None and session.can_undo())
        self.redo_action.setEnabled(session is not None and session.can_redo())
        for action in (self.save_edits_action, self.dataset_action, *self.tool_actions.values()):
            action.setEnabled(session is not None)
        self.setWindowModified(session is not None and session.modified)

    def _make_room_for_message(self, message: str) -> None:
        """The mesh and timing labels step aside while a message does not fit beside them (a warning cut
        off is a warning lost); the whole message is also the status bar's tooltip."""
        bar = self.statusBar()
        permanent = (self.times_status, self.mesh_status)
        beside = sum(w.sizeHint().width() for w in permanent if w.text()) + 12 * len(permanent)
        fits = bar.fontMetrics().horizontalAdvance(message) + 24 <= bar.width() - beside
        for widget in permanent:
            widget.setVisible(not message or fits)
        bar.setToolTip(message)

    # -- errors ----------------------------------------------------------------------------
    def show_error(self, title: str, message: str) -> None:
        """An error dialog that does not block the event loop (the old state stays as it was). ``message``
        is shown as it is: for an `SFCNError` its one line naming the file or setting at fault."""
        self.last_error = message
        self.statusBar().showMessage(f"{title}: {message}", 10000)
        box = QtWidgets.QMessageBox(QtWidgets.QMessageBox.Critical, title, message, QtWidgets.QMessageBox.Ok, self)
        box.setWindowModality(QtCore.Qt.WindowModal)
        # a second error goes on top of the first, which stays until it is read and closed
        box.finished.connect(lambda _result, b=box: self._error_closed(b))
        self.error_boxes.append(box)
        box.open()
        self.error_box = box

    def _error_closed(self, box) -> None:
        if box in self.error_boxes:
            self.error_boxes.remove(box)
        box.deleteLater()
        if self.error_box is box:
            self.error_box = self.error_boxes[-1] if self.error_boxes else None

    # -- opening meshes --------------------------------------------------------------------
    def open_dialog(self) -> None:
        start = layout.last_folder(self.settings, "mesh")
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open mesh", start, MESH_FILTER)
        if path:
            self.open_mesh(path)

    def open_mesh(self, path, labels_path=None) -> Job | None:
        """Load ``path`` off the GUI thread; on failure the loader's message is shown and the old mesh stays."""
        path = str(path)
        if not self.editor.confirm_discard():  # unsaved edits: saved, discarded, or the open is cancelled
            return None
        self.statusBar().showMessage(f"loading {path}…")
        return self.runner.start("load", tasks.load_mesh, path, str(labels_path) if labels_path else None,
                                 self.viewport.previewReady.emit, tag=path, on_success=self._on_mesh_loaded,
                                 on_failure=self._on_load_failed)

    def _on_load_failed(self, _path, message) -> None:
        self.viewport.end_preview()
        self.show_error("Cannot open the mesh", message)

    def _on_mesh_loaded(self, _path, loaded) -> None:
        mesh, self._loaded_poly, self._loaded_proxy, truth = loaded
        self.cancel_segment()
        self.refine.reset()
        self.document.set_mesh(mesh)
        self._loaded_poly = self._loaded_proxy = None
        self._add_recent(mesh.path)
        if mesh.path:
            layout.remember_folder(self.settings, "mesh", mesh.path)
        self.statusBar().showMessage(f"opened {mesh.path}", 5000)
        if truth is not None:
            self._apply_ground_truth(truth)
        self.meshLoaded.emit(mesh.path)

    def _on_mesh_changed(self) -> None:
        mesh = self.document.mesh
        poly = getattr(self, "_loaded_poly", None)
        ours = poly is not None and poly.n_cells == mesh.n_faces
        self.viewport.set_mesh(mesh, poly=poly if ours else None,
                               proxy=getattr(self, "_loaded_proxy", None) if ours else None)
        if self.compare_viewport is not None:
            self.compare_viewport.set_mesh(mesh, poly=self.viewport.poly, proxy=self.viewport.proxy)
        self.setWindowTitle(f"{mesh.name}[*] — SFCN Viewer")  # [*]: a star while edits are unsaved
        comps = mesh.n_components
        self.mesh_status.setText(f"{mesh.name}  ·  {mesh.n_faces:,} faces  ·  {mesh.n_vertices:,} vertices  ·  "
                                 f"{comps:,} component{'s' if comps != 1 else ''}")
        self.times_status.setText("")
        self.pick_panel.show_face(self.document, -1)
        self.truth_panel.show_comparison(self.document)
        self._update_enabled()

    # -- recent files and drag and drop ----------------------------------------------------
    def recent_files(self) -> list[str]:
        value = self.settings.value("recentFiles", [])
        if isinstance(value, str):
            value = [value]
        return [str(v) for v in (value or [])]

    def _add_recent(self, path) -> None:
        if not path:
            return
        path = str(Path(path).resolve())
        files = [path] + [p for p in self.recent_files() if p != path]
        self.settings.setValue("recentFiles", files[:MAX_RECENT])
        self.settings.sync()
        self._fill_recent()

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        files = self.recent_files()
        existing = [p for p in files if Path(p).is_file()]
        if existing != files:
            self.settings.setValue("recentFiles", existing)
            files = existing
        for i, path in enumerate(files):
            action = self.recent_menu.addAction(f"&{(i + 1) % 10} {Path(path).name}")
            action.setToolTip(path)
            action.triggered.connect(lambda _=False, p=path: self.open_mesh(p))
        self.recent_menu.setEnabled(bool(files))

    def dragEnterEvent(self, event):
        if event.mimeData().hasUrls() and any(u.isLocalFile() for u in event.mimeData().urls()):
            event.acceptProposedAction()

    def dropEvent(self, event):
        self.open_dropped([u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()])
        event.acceptProposedAction()

    def open_dropped(self, paths) -> None:
        """Files dropped on the window or a 3D view: the first mesh opens (with a label file dropped with
        it as its ground truth); a label file alone is the open mesh's ground truth."""
        from sfcn_core.mesh import MESH_SUFFIXES

        meshes = [p for p in paths if Path(p).suffix.lower() in MESH_SUFFIXES]
        labels = [p for p in paths if p not in meshes]
        if meshes:
            self.open_mesh(meshes[0], labels_path=labels[0] if labels else None)
        elif labels and self.document.mesh is not None:
            self.load_ground_truth(labels[0])

    # -- ground truth ----------------------------------------------------------------------
    def ground_truth_dialog(self) -> None:
        if self.document.mesh is None:
            return
        start = layout.last_folder(self.settings, "labels") or (
            str(Path(self.document.mesh.path).parent) if self.document.mesh.path else "")
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Load ground truth", start, LABEL_FILTER)
        if path:
            layout.remember_folder(self.settings, "labels", path)
            self.load_ground_truth(path)

    def load_ground_truth(self, path) -> Job | None:
        """Read a label file for the open mesh off the GUI thread, then show it; a file that does not fit
        shows why and the ground truth shown before stays."""
        return self.runner.start(
            "ground truth", tasks.ground_truth, str(path), self.document.mesh, tag=self.document.mesh,
            on_success=self._on_ground_truth_read,
            on_failure=lambda _mesh, message: self.show_error("Cannot load the ground truth", message))

    def _on_ground_truth_read(self, mesh, truth) -> None:
        if mesh is self.document.mesh:  # else another mesh was opened meanwhile
            self._apply_ground_truth(truth)

    def _apply_ground_truth(self, truth) -> None:
        """Show (path, `Labels`) as the ground truth, or the error of (path, message)."""
        path, labels = truth
        if isinstance(labels, str):
            self.show_error("Cannot load the ground truth", labels)
            return
        about = ([labels.seg_rule] if labels.seg_rule else []) + [f"made by: {line}" for line in labels.made_by]
        self.document.set_ground_truth(str(path), labels.labels, labels.names, about)
        if not self.document.current:
            self.document.set_current(doc.GROUND_TRUTH)
        self._refresh_compare()
        self.statusBar().showMessage(f"ground truth: {path}", 5000)
        return True

    # -- models ----------------------------------------------------------------------------
    def model_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Load model", layout.last_folder(self.settings, "model"),
                                                        MODEL_FILTER)
        if path:
            layout.remember_folder(self.settings, "model", path)
            self.add_model(path)

    def add_model(self, path, remember: bool = True) -> None:
        """Add a model file to the picker and choose it (a file that cannot be used shows why)."""
        self.chooser.add(path, remember=remember)

    def current_model_path(self) -> str | None:
        """The chosen model file, `app.tasks.BUNDLED` for every bundled model, or None."""
        return self.chooser.current_path()

    def set_category(self, category: str | None) -> None:
        """Segment as ``category`` (None or "" = the automatic choice)."""
        self.chooser.set_category(category)

    def _on_model_ready(self, _path) -> None:
        self._update_enabled()
        self._start_compute()

    # -- Segment ---------------------------------------------------------------------------
    def segment(self) -> Job | None:
        """Run the pipeline on the open mesh in a worker; does nothing while a run is going."""
        if self.document.mesh is None or self.busy("segment"):
            return None
        path = self.current_model_path()
        if not path:
            self.statusBar().showMessage("no model: load one (File > Load model) or train one (Segment > Train)", 8000)
            return None
        if self.chooser.current_models() is None:
            if self.busy("model"):
                self.statusBar().showMessage("the model is still loading; try again in a moment", 4000)
            else:
                self.statusBar().showMessage("the model could not be loaded", 4000)
            return None
        graphcut = self.model_panel.graphcut_check.isChecked()
        smoothness = self.refine.segment_started()
        smoothness = smoothness if graphcut else None
        mesh, paths, category = self.document.mesh, self.chooser.model_paths(), self.chooser.category()
        self.model_panel.set_running(True)
        self.category_prompt.hide()
        job = self.runner.start("segment", tasks.segment, mesh, paths, category, graphcut, smoothness,
                                tag=(mesh, paths, category), on_success=self._on_segmented,
                                on_failure=self._on_segment_failed, on_cancel=self._on_segment_cancelled,
                                on_progress=self.model_panel.show_progress)
        if job is None:
            return None
        self.statusBar().showMessage("segmenting…")
        return job

    def _segment_as(self, category: str) -> None:
        """The category prompt's answer: segment again as ``category``."""
        self.set_category(category)
        self.segment()

    def cancel_segment(self) -> None:
        """Cancel: the running Segment, and a graph cut running or waiting."""
        self.refine.cancel()
        if self.runner.cancel("segment"):
            self.model_panel.show_state("cancelling…")

    def _on_segmented(self, made_for, result) -> None:
        """``made_for``: the (mesh, model paths, category) the run was started with; a result that no longer
        matches what the window shows and offers is dropped."""
        mesh, paths, category = made_for
        self.model_panel.show_state("done", 1000)
        if mesh is not self.document.mesh:  # another mesh was opened meanwhile
            return
        if (paths, category) != (self.chooser.model_paths(), self.chooser.category()):
            self.model_panel.show_state("not shown")
            self.statusBar().showMessage("the model was changed while Segment ran, so its result is not shown: "
                                         "Segment again", 15000)
            self.refine.segment_ended()
            self._update_enabled()
            self.segmentFinished.emit("cancelled")
            return
        self.document.set_segmentation(result)
        self.refine.set_segmentation(result)  # after: it may drop the refined labels or cut them again
        self.document.set_current(doc.REFINED if self.document.refined is not None else doc.PREDICTED)
        seconds = dict(result.seconds)
        note = f"segmented as {result.category}"
        if category is None and len(result.category_scores) > 1:
            doubt = "" if result.category_confident else ", not confident"
            note += f" (automatic{doubt}: {scores_text(result.category_scores)})"
            if not result.category_confident:
                self.category_prompt.ask(result.category, result.category_scores)
        if result.warning:
            note += f"; {result.warning}"
        self.statusBar().showMessage(note, 15000)
        self.stage_seconds = {k: float(v) for k, v in seconds.items()}
        self._show_times()
        self._refresh_compare()
        self._update_enabled()
        self.segmentFinished.emit("succeeded")

    def _on_segment_failed(self, _mesh, message) -> None:
        self.model_panel.show_state("failed")
        self.show_error("Segment failed", message)
        self.refine.segment_ended()
        self.segmentFinished.emit("failed")

    def _on_segment_cancelled(self, _mesh) -> None:
        self.model_panel.show_state("cancelled", 0)
        self.statusBar().showMessage("Segment cancelled", 5000)
        self.refine.segment_ended()
        self.segmentFinished.emit("cancelled")

    # -- graph cut -------------------------------------------------------------------------
    def _on_refined(self, seconds: float) -> None:
        self.stage_seconds["graphcut"] = seconds
        self._show_times()
        self._refresh_compare()

    def _show_cut_state(self, *_) -> None:
        """Mark the refined labels stale in the status line while they are shown and a cut runs or waits."""
        self.cut_status.setText(self.refine.stale_note() if self.document.current == doc.REFINED else "")

    def _show_times(self) -> None:
        self.times_status.setText("  ".join(f"{k} {v:.2f}s" for k, v in self.stage_seconds.items()))

    def refine_settled(self) -> bool:
        """No graph cut waiting or running (for tests and scripts)."""
        return self.refine.settled()

    # -- display ---------------------------------------------------------------------------
    def _on_quantity_chosen(self, index) -> None:
        name = self.display_panel.quantity_combo.itemData(index)
        self.document.set_current(name or "")

    def _on_current_changed(self, name: str) -> None:
        self.display_panel.show_current(name)
        quantity = self.document.quantities.get(name)
        self.colours.show(quantity)
        if self.colours.colouring_for(quantity) is not None:
            self._raise_tab("colours")
        self._refresh_compare()
        self._update_enabled()

    def _raise_tab(self, name: str) -> None:
        """Bring dock ``name`` forward where it shares a tabbed place with others (it is not moved, opened
        or floated: the user's own layout stays)."""
        dock = self.docks[name]
        # the view action is unchecked for a dock the user closed, checked for one behind another's tab
        if dock.toggleViewAction().isChecked() and self.tabifiedDockWidgets(dock):
            dock.raise_()

    def keep_labels(self) -> str | None:
        """Segment > Keep labels for comparison: the shown labels kept as a quantity of their own
        (`Document.keep_labels`), chosen for the left view of side by side; its name, None without labels."""
        if self.document.shown_labels() is None:
            return None
        name = self.document.keep_labels()
        panel = self.display_panel
        panel.compare_name = name
        panel.set_quantities(self.document)
        self._refresh_compare()
        self.statusBar().showMessage(f"kept as \"{name}\": Segment again with another model or category, then "
                                     "View > Side by side (Ctrl+D) shows the two", 10000)
        return name

    def step_quantity(self, step: int) -> None:
        """Show the quantity ``step`` entries down (up when negative) the Show list, in its order."""
        combo = self.display_panel.quantity_combo
        names = [combo.itemData(i) or "" for i in range(combo.count()) if combo.itemText(i)]  # no separators
        i = names.index(self.document.current) if self.document.current in names else 0
        self.document.set_current(names[(i + step) % len(names)])

    def _on_edges(self, on: bool) -> None:
        self.edges_action.setChecked(on)
        self.viewport.set_edges(on)
        if self.compare_viewport is not None:
            self.compare_viewport.set_edges(on)

    def set_wireframe(self, on: bool) -> None:
        """Edges only (View > Wireframe, W) or the surface (View > Surface, S), in both views."""
        (self.wireframe_action if on else self.surface_action).setChecked(True)
        for view in (self.viewport, self.compare_viewport):
            if view is not None:
                view.set_wireframe(on)

    def viewport_reset(self) -> None:
        self.viewport.reset_camera()

    def _on_picked(self, face: int) -> None:
        self.viewport.highlight_face(face)
        if self.compare_viewport is not None and self.compare_viewport.isVisible():
            self.compare_viewport.highlight_face(face)
        self.pick_panel.show_face(self.document, face)
        if face >= 0:
            self._raise_tab("pick")

    def set_side_by_side(self, on: bool) -> None:
        """The ground truth (or the quantity Display > Left names) on the left, the shown quantity on the
        right, one camera for both."""
        self.compare_action.setChecked(on)
        if self.display_panel.compare_check.isChecked() != on:
            self.display_panel.compare_check.setChecked(on)
        if on and self.compare_viewport is None:
            self.compare_viewport = Viewport(self, title="ground truth")
            self.splitter.insertWidget(0, self.compare_viewport)
            self.viewport.link_camera(self.compare_viewport)
            if self.document.mesh is not None:
                self.compare_viewport.set_mesh(self.document.mesh, poly=self.viewport.poly, proxy=self.viewport.proxy)
                self.viewport.link_camera(self.compare_viewport)
            self.compare_viewport.set_edges(self.viewport.edges_shown())
            self.compare_viewport.facePicked.connect(self.document.set_picked)
            self.compare_viewport.filesDropped.connect(self.open_dropped)
            self.compare_viewport.set_wireframe(self.wireframe_action.isChecked())
            self.view_options.apply(self.compare_viewport)
        if self.compare_viewport is not None:
            self.compare_viewport.setVisible(on)
            if not on:
                self.viewport.set_title("")
            if on:
                half = max(self.splitter.width() // 2, 100)
                self.splitter.setSizes([half, half])
                if self.document.current in ("", doc.GROUND_TRUTH):
                    for name in (doc.REFINED, doc.PREDICTED):
                        if name in self.document.quantities:
                            self.document.set_current(name)
                            break
                self._refresh_compare()

    def _refresh_compare(self) -> None:
        view = self.compare_viewport
        if view is None or not view.isVisible() or self.document.mesh is None:
            self.viewport.set_title("")
            return
        self.viewport.set_title(self.document.current or "surface")
        name = self.display_panel.compared(self.document)  # the ground truth unless another is chosen
        agree = self.document.agreement(name, self.document.current) if name != self.document.current else None
        view.set_title((name or "surface") + ("" if agree is None else f": agrees on {agree:.1%} of the area"))
        q = self.document.quantities.get(name)
        view.show_quantity(q, self.colours.colouring_for(q))
        view.highlight_face(self.document.picked)

    # -- export ----------------------------------------------------------------------------
    def export_dialog(self, kind: str) -> QtWidgets.QFileDialog | None:
        """A save dialog (not blocking) for the shown labels, one filter per `LABEL_KINDS` with ``kind``'s
        chosen, or for a PNG (``kind`` "png"); the chosen filter's suffix is added to a name typed without
        one (before the dialog asks about replacing a file). Accepting it exports; returns the dialog."""
        mesh = self.document.mesh
        if mesh is None:
            return None
        stem = Path(mesh.path).stem if mesh.path else "mesh"
        kinds = ("png",) if kind == "png" else LABEL_KINDS
        name = {"seg": f"{stem}.seg", "png": f"{stem}.png"}.get(kind, f"{stem}_labelled.{kind}")
        start = str(Path(mesh.path).with_name(name)) if mesh.path else name
        if self.export_file_dialog is not None:
            self.export_file_dialog.deleteLater()  # one dialog at a time, not one more child per export
        dialog = QtWidgets.QFileDialog(self, "Export labels" if kind != "png" else "Save screenshot", start)
        dialog.setAcceptMode(QtWidgets.QFileDialog.AcceptSave)
        filters = [FILTERS[k] for k in kinds]
        dialog.setNameFilters(filters)
        dialog.selectNameFilter(FILTERS[kind])
        dialog.setDefaultSuffix(kind)

        def chosen() -> str:
            name_filter = dialog.selectedNameFilter()
            return kinds[filters.index(name_filter)] if name_filter in filters else kind

        dialog.filterSelected.connect(lambda _filter: dialog.setDefaultSuffix(chosen()))

        def accepted(path: str) -> None:
            if kind != "png":
                self.export_kind = chosen()
            self.export(kind_for(path, chosen()), path)

        dialog.fileSelected.connect(accepted)
        dialog.setWindowModality(QtCore.Qt.WindowModal)
        dialog.open()
        self.export_file_dialog = dialog
        return dialog

    def export(self, kind: str, path) -> bool:
        """Write the shown labels (`LABEL_KINDS`: `app.export.export_labels`) or the 3D view (PNG) to
        ``path`` (its suffix added where missing) atomically; a failure is shown with its message and
        gives False."""
        try:
            if kind == "png":
                path = export_png(path, self.viewport.screenshot())
            else:
                path = export_labels(self.document, kind, path)
        except (SFCNError, ValueError, OSError) as exc:
            self.show_error("Export failed", str(exc))
            return False
        self.statusBar().showMessage(f"wrote {path}", 5000)
        return True

    # -- training and about ----------------------------------------------------------------
    def open_training(self):
        from .training import TrainingDialog

        if getattr(self, "training_dialog", None) is None:
            self.training_dialog = TrainingDialog(self)
            self.training_dialog.modelReady.connect(lambda p: self.add_model(p))
        if not self.training_dialog.is_running():  # fine-tuning starts from the model chosen for Segment
            from sfcn_core.models import bundled_model_paths

            bundled = [str(p) for p in bundled_model_paths()]
            paths = self.chooser.model_paths() or (bundled if len(bundled) == 1 else [""])
            used = getattr(self.document.segmentation, "model_path", None)  # of several: the one that segmented
            self.training_dialog.set_base_model(used if used in paths else paths[0])
        self.training_dialog.show()
        self.training_dialog.raise_()
        return self.training_dialog

    def capture_dialog(self):
        """File > Screenshot options: resolution, background, legend; Save… or Copy (not blocking)."""
        from .capture import CaptureDialog

        if getattr(self, "capture_dialog_", None) is None:
            self.capture_dialog_ = CaptureDialog(self, self.settings)
        self.capture_dialog_.show()
        self.capture_dialog_.raise_()
        return self.capture_dialog_

    def views(self) -> list[Viewport]:
        """The 3D views: the main one first, then the side-by-side one once made."""
        return [v for v in (self.viewport, self.compare_viewport) if v is not None]

    def show_controls(self):
        """Help > Controls: the mouse and key controls (a dialog that does not block)."""
        from .controls_help import show_controls

        self.controls_dialog = show_controls(self)
        return self.controls_dialog

    def about(self) -> None:
        box = QtWidgets.QMessageBox(self)
        box.setWindowTitle("About SFCN Viewer")
        box.setTextFormat(QtCore.Qt.RichText)
        box.setText(ABOUT + f"<p>Version {__version__}: {versions()}</p>")  # what a bug report needs
        box.setStandardButtons(QtWidgets.QMessageBox.Ok)
        box.open()
        self.about_box = box

    # -- shutdown --------------------------------------------------------------------------
    def closeEvent(self, event):
        if not self.editor.confirm_discard():
            event.ignore()
            return
        from . import compute

        layout.save_layout(self, self.settings)
        self.runner.cancel_all()
        if not self.runner.wait(("segment", "refine", "compute"), CLOSE_WAIT_S):
            compute.shared_client().terminate()  # it did not answer the cancel promptly: the next run starts anew
        self.runner.stop_all(timeout_s=30)
        dialog = getattr(self, "training_dialog", None)
        if dialog is not None:
            dialog.stop_process()
        self.viewport.close_view()
        if self.compare_viewport is not None:
            self.compare_viewport.close_view()
        super().closeEvent(event)
        if event.isAccepted() and self._holds_collector:
            self._holds_collector = False
            gui_thread_collector.release()
