"""The side panels: model and Segment, display, picked face, ground truth. Small painted widgets for the
probability bars and the descriptor heat maps (the training curves are `app.plots`)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from sfcn_core.labels import palette, strip_category

from . import document as doc


def viridis_table() -> np.ndarray:
    """(256, 3) uint8 viridis, from VTK's copy (the same map as the 3D view's scalar bar)."""
    import pyvista as pv

    lut = pv.LookupTable("viridis")
    return (np.array([lut.GetTableValue(i)[:3] for i in range(256)]) * 255).round().astype(np.uint8)


_VIRIDIS = None


def viridis(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    global _VIRIDIS
    if _VIRIDIS is None:
        _VIRIDIS = viridis_table()
    t = np.clip((np.asarray(values, dtype=np.float64) - lo) / max(hi - lo, 1e-12), 0, 1)
    return _VIRIDIS[np.round(t * 255).astype(int)]


class HeatMap(QtWidgets.QWidget):
    """A small (rows, cols) histogram drawn as coloured cells, like the thesis's figures 17c and 24c."""

    def __init__(self, title: str, row_axis: str, col_axis: str, parent=None):
        super().__init__(parent)
        self.title, self.row_axis, self.col_axis = title, row_axis, col_axis
        self.values: np.ndarray | None = None
        self.setMinimumSize(150, 150)
        self.setSizePolicy(QtWidgets.QSizePolicy.Expanding, QtWidgets.QSizePolicy.Preferred)

    def set_values(self, values: np.ndarray | None) -> None:
        self.values = None if values is None else np.array(values, dtype=np.float64)
        self.update()

    def sizeHint(self):
        return QtCore.QSize(170, 170)

    def paintEvent(self, _event):
        p = QtGui.QPainter(self)
        p.setRenderHint(QtGui.QPainter.Antialiasing, False)
        fm = p.fontMetrics()
        top = fm.height() + 4
        left = fm.height() + 4
        bottom = fm.height() + 4
        p.drawText(QtCore.QRect(0, 0, self.width(), top), QtCore.Qt.AlignCenter, self.title)
        area = QtCore.QRect(left, top, self.width() - left - 4, self.height() - top - bottom)
        p.drawText(QtCore.QRect(left, self.height() - bottom, area.width(), bottom), QtCore.Qt.AlignCenter,
                   self.col_axis)
        p.save()
        p.translate(0, top + area.height() / 2)
        p.rotate(-90)
        p.drawText(QtCore.QRect(-area.height() // 2, 0, area.height(), left), QtCore.Qt.AlignCenter, self.row_axis)
        p.restore()
        if self.values is None:
            p.drawText(area, QtCore.Qt.AlignCenter, "no face picked")
            return
        rows, cols = self.values.shape
        cell = min(area.width() / cols, area.height() / rows)
        x0 = area.left() + (area.width() - cell * cols) / 2
        y0 = area.top() + (area.height() - cell * rows) / 2
        colours = viridis(self.values, 0.0, max(float(self.values.max()), 1e-12))
        for r in range(rows):  # at most 8x8 cells: a loop is clearer than anything else here
            for c in range(cols):
                p.fillRect(QtCore.QRectF(x0 + c * cell, y0 + r * cell, cell + 0.5, cell + 0.5),
                           QtGui.QColor(*colours[r, c].tolist()))
        p.setPen(QtGui.QColor(40, 40, 40))
        p.drawRect(QtCore.QRectF(x0, y0, cell * cols, cell * rows))


class ProbabilityBars(QtWidgets.QWidget):
    """Class probabilities as horizontal bars in the labels' colours; the most likely label in bold."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.names: list[str] = []
        self.values = np.zeros(0)
        self.colours = np.zeros((0, 3), np.uint8)
        self.empty_text = "no face picked"
        self.setSizePolicy(QtWidgets.QSizePolicy.Expanding, QtWidgets.QSizePolicy.Fixed)

    def set_values(self, names, values, colours) -> None:
        self.names = list(names)
        self.values = np.asarray(values, dtype=np.float64)
        self.colours = np.asarray(colours, dtype=np.uint8)
        self.setFixedHeight(max(1, len(self.names)) * 18 + 6)
        self.update()

    def paintEvent(self, _event):
        p = QtGui.QPainter(self)
        fm = p.fontMetrics()
        if not self.names:
            p.drawText(self.rect(), QtCore.Qt.AlignCenter, self.empty_text)
            return
        name_w = max(fm.horizontalAdvance(n) for n in self.names) + 8
        value_w = fm.horizontalAdvance("100.0%") + 6
        bar_w = max(10, self.width() - name_w - value_w - 4)
        best = int(np.argmax(self.values))
        for i, (name, v) in enumerate(zip(self.names, self.values)):
            y = 3 + i * 18
            font = p.font()
            font.setBold(i == best)
            p.setFont(font)
            p.setPen(self.palette().color(QtGui.QPalette.WindowText))
            p.drawText(QtCore.QRect(0, y, name_w - 4, 16), QtCore.Qt.AlignRight | QtCore.Qt.AlignVCenter, name)
            p.fillRect(QtCore.QRect(name_w, y + 2, bar_w, 12), QtGui.QColor(60, 60, 60, 60))
            p.fillRect(QtCore.QRect(name_w, y + 2, int(round(bar_w * float(v))), 12),
                       QtGui.QColor(*self.colours[i % len(self.colours)].tolist()))
            p.drawText(QtCore.QRect(name_w + bar_w + 4, y, value_w, 16), QtCore.Qt.AlignLeft | QtCore.Qt.AlignVCenter,
                       f"{100 * v:.1f}%")


class ModelPanel(QtWidgets.QGroupBox):
    """Model picker, category, Segment/Cancel, progress, graph-cut toggle and smoothness slider."""

    SLIDER_STEPS = 100
    # a job's progress repaints the bar at most this often: with software OpenGL every repaint recomposes the
    # whole window, and a burst of them stalled the GUI (BENCHMARKS.md, "Viewer stalls: progress repaints
    # and messages")
    PROGRESS_INTERVAL_MS = 100

    def __init__(self, parent=None):
        super().__init__("Segment", parent)
        form = QtWidgets.QGridLayout(self)
        self.model_combo = QtWidgets.QComboBox()
        self.model_combo.setSizeAdjustPolicy(QtWidgets.QComboBox.AdjustToMinimumContentsLengthWithIcon)
        self.model_combo.setMinimumContentsLength(14)
        self.load_model_button = QtWidgets.QToolButton()
        self.load_model_button.setText("…")
        self.load_model_button.setToolTip("Load a model file (Ctrl+M)")
        self.category_combo = QtWidgets.QComboBox()
        self.segment_button = QtWidgets.QPushButton("Segment")
        self.segment_button.setToolTip("Run the network on this mesh (Ctrl+R)")
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.progress = QtWidgets.QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setValue(0)
        self.progress.setTextVisible(True)
        self.progress.setFormat("idle")
        self._pending_progress: tuple[str, float] | None = None
        self._progress_timer = QtCore.QTimer(self)
        self._progress_timer.setSingleShot(True)
        self._progress_timer.setInterval(self.PROGRESS_INTERVAL_MS)
        self._progress_timer.timeout.connect(self._flush_progress)
        self.graphcut_check = QtWidgets.QCheckBox("Graph cut")
        self.graphcut_check.setChecked(True)
        self.slider = QtWidgets.QSlider(QtCore.Qt.Horizontal)
        self.slider.setRange(0, self.SLIDER_STEPS)
        self.slider.setValue(self.SLIDER_STEPS // 2)
        self.slider.setToolTip("Graph-cut smoothness (log scale): moving it re-runs only the cut")
        self.smoothness_label = QtWidgets.QLabel()
        self.smoothness_label.setMinimumWidth(48)
        from sfcn_core.graphcut import DEFAULT_SMOOTHNESS

        self.default_smoothness = float(DEFAULT_SMOOTHNESS)
        form.addWidget(QtWidgets.QLabel("Model"), 0, 0)
        form.addWidget(self.model_combo, 0, 1)
        form.addWidget(self.load_model_button, 0, 2)
        form.addWidget(QtWidgets.QLabel("Category"), 1, 0)
        form.addWidget(self.category_combo, 1, 1, 1, 2)
        buttons = QtWidgets.QHBoxLayout()
        buttons.addWidget(self.segment_button, 1)
        buttons.addWidget(self.cancel_button)
        form.addLayout(buttons, 2, 0, 1, 3)
        form.addWidget(self.progress, 3, 0, 1, 3)
        form.addWidget(self.graphcut_check, 4, 0, 1, 3)
        form.addWidget(QtWidgets.QLabel("Smoothness"), 5, 0)
        form.addWidget(self.slider, 5, 1)
        form.addWidget(self.smoothness_label, 5, 2)
        self.slider.valueChanged.connect(self._show_smoothness)
        self._show_smoothness()

    def smoothness(self) -> float:
        """The slider's smoothness: default x 10^((v - 50) / 25), 0.01x .. 100x the default."""
        return float(self.default_smoothness * 10 ** ((self.slider.value() - self.SLIDER_STEPS / 2) / 25.0))

    def set_smoothness(self, value: float) -> None:
        v = 25.0 * math.log10(max(value, 1e-12) / self.default_smoothness) + self.SLIDER_STEPS / 2
        self.slider.setValue(int(round(min(max(v, 0), self.SLIDER_STEPS))))

    def _show_smoothness(self, *_):
        self.smoothness_label.setText(f"{self.smoothness():.3g}")

    def set_running(self, running: bool) -> None:
        self.segment_button.setEnabled(not running)
        self.cancel_button.setEnabled(running)
        self.model_combo.setEnabled(not running)
        self.category_combo.setEnabled(not running)
        if running:
            self.show_state("starting…", 0)

    def show_progress(self, stage: str, fraction: float) -> None:
        """A running job's ``stage`` and ``fraction`` of it: shown at once when the bar has not changed for
        `PROGRESS_INTERVAL_MS`, else the latest value when that interval ends."""
        self._pending_progress = (stage, fraction)
        if not self._progress_timer.isActive():
            self._flush_progress()

    def _flush_progress(self) -> None:
        if self._pending_progress is None:
            return
        stage, fraction = self._pending_progress
        self._pending_progress = None
        self.progress.setValue(int(round(1000 * min(max(fraction, 0.0), 1.0))))
        self.progress.setFormat(f"{stage} %p%")
        self._progress_timer.start()

    def show_state(self, text: str, value: int | None = None) -> None:
        """What the bar says outside a job's progress ("done", "cancelled", ...; ``value`` in 0..1000, None:
        as it is), at once; progress still waiting to be shown is dropped."""
        self._pending_progress = None
        self._progress_timer.stop()
        if value is not None:
            self.progress.setValue(value)
        self.progress.setFormat(text)


def fill_quantity_combo(combo: QtWidgets.QComboBox, document: doc.Document, selected: str) -> None:
    """"surface", then the label quantities, then the features (separators between), ``selected`` chosen
    (the first entry where it is not there); no signal is emitted."""
    combo.blockSignals(True)
    combo.clear()
    combo.addItem("surface", "")
    for group in ("labels", "features"):
        names = document.names(group)
        if names:
            combo.insertSeparator(combo.count())
            for name in names:
                combo.addItem(name, name)
    combo.setCurrentIndex(max(combo.findData(selected), 0))
    combo.blockSignals(False)


class DisplayPanel(QtWidgets.QGroupBox):
    """The one quantity selector (Polyscope-style), edges on/off, reset camera, and side by side with a
    quantity of choice (the ground truth by default) on the left."""

    def __init__(self, parent=None):
        super().__init__("Display", parent)
        grid = QtWidgets.QGridLayout(self)
        self.quantity_combo = QtWidgets.QComboBox()
        self.quantity_combo.setMaxVisibleItems(24)
        self.quantity_combo.setSizeAdjustPolicy(QtWidgets.QComboBox.AdjustToMinimumContentsLengthWithIcon)
        self.quantity_combo.setMinimumContentsLength(16)
        self.edges_check = QtWidgets.QCheckBox("Edges")
        self.compare_check = QtWidgets.QCheckBox("Side by side")
        self.compare_check.setToolTip("Left: the quantity chosen below (ground truth by default); one camera (Ctrl+D)")
        self.reset_button = QtWidgets.QPushButton("Reset camera")
        grid.addWidget(QtWidgets.QLabel("Show"), 0, 0)
        grid.addWidget(self.quantity_combo, 0, 1, 1, 2)
        grid.addWidget(self.edges_check, 1, 0)
        grid.addWidget(self.compare_check, 1, 1)
        grid.addWidget(self.reset_button, 1, 2)
        self.compare_combo = QtWidgets.QComboBox()
        self.compare_combo.setMaxVisibleItems(24)
        self.compare_combo.setSizeAdjustPolicy(QtWidgets.QComboBox.AdjustToMinimumContentsLengthWithIcon)
        self.compare_combo.setMinimumContentsLength(16)
        self.compare_combo.setToolTip("What the left view shows side by side")
        self.compare_combo.currentIndexChanged.connect(self._compare_chosen)
        self.compare_name = doc.GROUND_TRUTH  # the left view's quantity, kept while it is not there
        grid.addWidget(QtWidgets.QLabel("Left"), 2, 0)
        grid.addWidget(self.compare_combo, 2, 1, 1, 2)

    def _compare_chosen(self, index: int) -> None:
        self.compare_name = self.compare_combo.itemData(index) or ""

    def set_quantities(self, document: doc.Document) -> None:
        fill_quantity_combo(self.quantity_combo, document, document.current)
        fill_quantity_combo(self.compare_combo, document, self.compare_name)

    def compared(self, document: doc.Document) -> str:
        """The quantity the left view shows: the one chosen, else the ground truth, else none ("")."""
        for name in (self.compare_name, doc.GROUND_TRUTH):
            if name in document.quantities:
                return name
        return ""

    def show_current(self, name: str) -> None:
        index = self.quantity_combo.findData(name)
        if index >= 0 and index != self.quantity_combo.currentIndex():
            self.quantity_combo.blockSignals(True)
            self.quantity_combo.setCurrentIndex(index)
            self.quantity_combo.blockSignals(False)


def quantity_value_text(q: doc.Quantity, face: int) -> str:
    """The value of quantity ``q`` at ``face`` as the picked-face panel shows it: a label's name (without
    the category; "unlabelled" for -1), a scalar to 4 significant digits."""
    v = q.values[face]
    if q.kind == doc.CATEGORICAL:
        v = int(v)
        if v < 0:
            return "unlabelled"
        return strip_category(q.label_names[v]) if v < len(q.label_names) else str(v)
    return f"{float(v):.4g}"


class FaceValues(QtWidgets.QTableWidget):
    """The picked face's value of every quantity of the document, one row each (name, value)."""

    def __init__(self, parent=None):
        super().__init__(0, 2, parent)
        self.setHorizontalHeaderLabels(["quantity", "value"])
        self.verticalHeader().setVisible(False)
        self.setEditTriggers(QtWidgets.QAbstractItemView.NoEditTriggers)
        header = self.horizontalHeader()
        header.setSectionResizeMode(0, QtWidgets.QHeaderView.Stretch)
        header.setSectionResizeMode(1, QtWidgets.QHeaderView.ResizeToContents)
        self.verticalHeader().setDefaultSectionSize(self.fontMetrics().height() + 4)
        self.setMinimumHeight(120)

    def show_values(self, document: doc.Document, face: int) -> None:
        quantities = list(document.quantities.values()) if face >= 0 else []
        self.setRowCount(len(quantities))
        for row, q in enumerate(quantities):
            value = QtWidgets.QTableWidgetItem(quantity_value_text(q, face))
            value.setTextAlignment(QtCore.Qt.AlignRight | QtCore.Qt.AlignVCenter)
            name = QtWidgets.QTableWidgetItem(q.name)
            if q.name == document.current:
                font = name.font()
                font.setBold(True)
                name.setFont(font)
            self.setItem(row, 0, name)
            self.setItem(row, 1, value)

    def values(self) -> dict[str, str]:
        """Quantity name -> the text shown for it."""
        return {self.item(r, 0).text(): self.item(r, 1).text() for r in range(self.rowCount())}


class PickPanel(QtWidgets.QGroupBox):
    """The picked face: index, position, vertex ids, label, every quantity's value there, class
    probabilities, shape context (5x6) and spin image (8x8)."""

    def __init__(self, parent=None):
        super().__init__("Picked face", parent)
        layout = QtWidgets.QVBoxLayout(self)
        self.info = QtWidgets.QLabel("Click the surface to pick a face.")
        self.info.setWordWrap(True)
        self.info.setTextInteractionFlags(QtCore.Qt.TextSelectableByMouse)
        self.bars = ProbabilityBars()
        maps = QtWidgets.QHBoxLayout()
        self.shape_context_map = HeatMap("shape context 5x6", "log r", "angle")
        self.spin_image_map = HeatMap("spin image 8x8", "beta", "alpha")
        maps.addWidget(self.shape_context_map)
        maps.addWidget(self.spin_image_map)
        self.values_table = FaceValues()
        layout.addWidget(self.info)
        layout.addWidget(self.values_table)
        layout.addWidget(self.bars)
        layout.addLayout(maps)
        self.face = -1
        self.label_text = ""

    def show_face(self, document: doc.Document, face: int) -> None:
        self.face = face
        if face < 0 or document.mesh is None:
            self.info.setText("Click the surface to pick a face.")
            self.values_table.show_values(document, -1)
            self.label_text = ""
            self.bars.set_values([], [], np.zeros((0, 3)))
            self.shape_context_map.set_values(None)
            self.spin_image_map.set_values(None)
            return
        lines = [f"<b>face {face}</b> of {document.mesh.n_faces:,}"
                 + (f" (file face {int(document.mesh.source_face[face])})"
                    if document.mesh.n_source_faces != document.mesh.n_faces else "")]
        self.label_text = ""
        for name in (doc.EDITED, doc.REFINED, doc.PREDICTED, doc.GROUND_TRUTH):
            q = document.quantities.get(name)
            if q is not None:
                v = int(q.values[face])
                text = strip_category(q.label_names[v]) if 0 <= v < len(q.label_names) else (
                    "unlabelled" if v < 0 else str(v))
                lines.append(f"{name}: <b>{text}</b>")
                if not self.label_text:
                    self.label_text = text
        mesh = document.mesh
        corners = mesh.faces[face]
        centroid = mesh.face_centroids[face]
        lines.append("centroid (" + ", ".join(f"{c:.4g}" for c in centroid) + ")")
        lines.append("vertices " + ", ".join(str(int(v)) for v in corners))
        self.info.setText("<br>".join(lines))
        self.values_table.show_values(document, face)
        if document.probabilities is not None:
            names = document.label_names
            colours = document.label_colours()  # the view's colours: those of the ground truth's labels
            self.bars.set_values([strip_category(n) for n in names], document.probabilities[face],
                                 palette(len(names)) if colours is None else colours)
        else:
            self.bars.empty_text = "no class probabilities (run Segment)"
            self.bars.set_values([], [], np.zeros((0, 3)))
        if document.features is not None:
            from sfcn_core.features import face_histograms

            shape_context, spin_image = face_histograms(document.features, face)
            self.shape_context_map.set_values(shape_context)
            self.spin_image_map.set_values(spin_image)
        else:
            self.shape_context_map.set_values(None)
            self.spin_image_map.set_values(None)


def _percent(value: float) -> str:
    """0.9123 -> "91.23%"; "-" for nan (no face has a ground-truth label)."""
    return f"{100 * value:.2f}%" if np.isfinite(value) else "-"


class GroundTruthPanel(QtWidgets.QGroupBox):
    """Ground-truth file, accuracies (area-weighted and per face) and the per-label precision/recall table."""

    def __init__(self, parent=None):
        super().__init__("Ground truth", parent)
        layout = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.file_label = QtWidgets.QLabel("none loaded")
        self.file_label.setWordWrap(True)
        self.load_button = QtWidgets.QPushButton("Load…")
        self.load_button.setToolTip("Load a label file: PSB _labels.txt, .seg, labelled PLY or MeshCNN .eseg (Ctrl+G)")
        row.addWidget(self.file_label, 1)
        row.addWidget(self.load_button)
        self.accuracy_label = QtWidgets.QLabel("")
        self.accuracy_label.setWordWrap(True)
        self.table = QtWidgets.QTableWidget(0, 4)
        self.table.setHorizontalHeaderLabels(["label", "precision", "recall", "area"])
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.NoEditTriggers)
        header = self.table.horizontalHeader()
        header.setSectionResizeMode(0, QtWidgets.QHeaderView.Stretch)
        for column in (1, 2, 3):
            header.setSectionResizeMode(column, QtWidgets.QHeaderView.ResizeToContents)
        self.table.setMinimumHeight(120)
        self.table.setToolTip("Area-weighted, for the refined labels where the graph cut is on")
        layout.addLayout(row)
        layout.addWidget(self.accuracy_label)
        layout.addWidget(self.table)
        self.accuracies: dict[str, float] = {}  # shown source (predicted, refined) -> area-weighted accuracy
        self.face_accuracies: dict[str, float] = {}  # -> per-face accuracy (each face counts once)
        self._table_cells: list[list[str]] = []  # the table's texts as last shown, row by row

    def show_comparison(self, document: doc.Document) -> None:
        """The document's ground truth and comparisons; the table is rebuilt only when its texts change (the
        edit mode calls this after every brush dab, and a repaint costs a whole window's composition with
        software OpenGL; a QLabel given its own text again does not repaint)."""
        gt = document.ground_truth
        self.file_label.setText("none loaded" if gt is None else Path(gt.path).name)
        self.file_label.setToolTip("" if gt is None else "\n".join([gt.path, *gt.about]))
        self.accuracies = {k: c.accuracy for k, c in document.comparison.items()}
        self.face_accuracies = {k: c.face_accuracy for k, c in document.comparison.items()}
        rows = [f"<tr><td>{row}&nbsp;</td><td align='right'><b>{_percent(self.accuracies[source])}</b></td>"
                f"<td align='right'>{_percent(self.face_accuracies[source])}</td></tr>"
                for source, row in ((doc.PREDICTED, "predicted"), (doc.REFINED, "refined"), (doc.EDITED, "edited"))
                if source in document.comparison]
        if rows:  # the area-weighted figure is the one `sfcn eval` reports first, hence in bold
            self.accuracy_label.setText("<table cellspacing='2'><tr><th align='left'>accuracy</th>"
                                        "<th>&nbsp;area-weighted</th><th>&nbsp;per face</th></tr>"
                                        + "".join(rows) + "</table>")
        else:
            self.accuracy_label.setText("Segment to compare with the ground truth." if gt is not None else "")
        source = doc.REFINED if doc.REFINED in document.comparison else doc.PREDICTED
        comp = document.comparison.get(source)
        cells = [] if comp is None else [
            [strip_category(name)] + [("-" if not np.isfinite(v) else f"{100 * v:.1f}%")
                                      for v in (comp.precision[i], comp.recall[i], comp.truth_area[i])]
            for i, name in enumerate(document.label_names)]
        if cells == self._table_cells:
            return
        self._table_cells = cells
        self.table.setRowCount(len(cells))
        for i, row in enumerate(cells):
            for j, text in enumerate(row):
                item = QtWidgets.QTableWidgetItem(text)
                if j:
                    item.setTextAlignment(QtCore.Qt.AlignRight | QtCore.Qt.AlignVCenter)
                self.table.setItem(i, j, item)
