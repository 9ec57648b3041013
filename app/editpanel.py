"""The edit mode's widgets: the Edit panel (start from, tools, brush radius, the label palette, add, rename
and merge, undo and redo, live refinement, save, add to dataset) and the Add-to-dataset dialog. Widgets
only: `app.editor.EditController` does the work and fills them."""
from __future__ import annotations

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from .editing import ERASE, FILL, PAINT

RADIUS_STEPS = 200  # the brush slider: 0.1% .. 20% of the mesh's bounding-box diagonal
DEFAULT_RADIUS = 30  # 3%


def swatch(colour) -> QtGui.QIcon:
    """A small square icon of one (3,) uint8 colour."""
    pixmap = QtGui.QPixmap(14, 14)
    pixmap.fill(QtGui.QColor(*[int(c) for c in colour]))
    return QtGui.QIcon(pixmap)


class EditPanel(QtWidgets.QGroupBox):
    """Edit labels: one check box starts and ends the edit mode; the rest is enabled while it is on."""

    def __init__(self, parent=None):
        super().__init__("Edit labels", parent)
        grid = QtWidgets.QGridLayout(self)
        self.edit_check = QtWidgets.QCheckBox("Edit")
        self.edit_check.setToolTip("Paint labels on the surface (Ctrl+Shift+E); Alt + drag turns the camera")
        self.source_combo = QtWidgets.QComboBox()
        self.source_combo.setToolTip("The labels the edits start from")
        self.chosen_source: str | None = None  # what the user picked in the list; None: the first offered
        self.source_combo.activated.connect(lambda _i: setattr(self, "chosen_source", self.source()))
        grid.addWidget(self.edit_check, 0, 0)
        grid.addWidget(self.source_combo, 0, 1, 1, 3)

        self.tool_buttons: dict[str, QtWidgets.QToolButton] = {}
        self.tools = QtWidgets.QButtonGroup(self)
        tools = QtWidgets.QHBoxLayout()
        for tool, text, tip in ((PAINT, "Brush", "Paint the chosen label under the brush"),
                                (FILL, "Fill", "A click fills the whole part under the cursor with the chosen label"),
                                (ERASE, "Eraser", "Take painted strokes back under the brush")):
            button = QtWidgets.QToolButton()
            button.setText(text)
            button.setToolTip(tip)
            button.setCheckable(True)
            button.setToolButtonStyle(QtCore.Qt.ToolButtonTextOnly)
            self.tools.addButton(button)
            self.tool_buttons[tool] = button
            tools.addWidget(button)
        self.tool_buttons[PAINT].setChecked(True)
        grid.addLayout(tools, 1, 0, 1, 4)

        self.radius_slider = QtWidgets.QSlider(QtCore.Qt.Horizontal)
        self.radius_slider.setRange(1, RADIUS_STEPS)
        self.radius_slider.setValue(DEFAULT_RADIUS)
        self.radius_slider.setToolTip("Brush radius, in % of the mesh's bounding-box diagonal")
        self.radius_label = QtWidgets.QLabel()
        self.radius_label.setMinimumWidth(44)
        grid.addWidget(QtWidgets.QLabel("Radius"), 2, 0)
        grid.addWidget(self.radius_slider, 2, 1, 1, 2)
        grid.addWidget(self.radius_label, 2, 3)
        self.radius_slider.valueChanged.connect(self._show_radius)
        self._show_radius()

        self.label_list = QtWidgets.QListWidget()
        self.label_list.setToolTip("The label to paint")
        self.label_list.setMinimumHeight(110)
        grid.addWidget(self.label_list, 3, 0, 1, 4)
        self.label_list.currentRowChanged.connect(lambda _row: self._fill_merge_targets())  # never merge into itself
        self.name_edit = QtWidgets.QLineEdit()
        self.name_edit.setPlaceholderText("label name")
        self.add_button = QtWidgets.QPushButton("Add")
        self.add_button.setToolTip("Add a label of this name")
        self.rename_button = QtWidgets.QPushButton("Rename")
        self.rename_button.setToolTip("Give the chosen label this name")
        grid.addWidget(self.name_edit, 4, 0, 1, 2)
        grid.addWidget(self.add_button, 4, 2)
        grid.addWidget(self.rename_button, 4, 3)
        self.merge_combo = QtWidgets.QComboBox()
        self.merge_combo.setToolTip("The label the chosen label becomes")
        self.merge_button = QtWidgets.QPushButton("Merge into")
        self.merge_button.setToolTip("The chosen label becomes this one everywhere")
        grid.addWidget(self.merge_button, 5, 0)
        grid.addWidget(self.merge_combo, 5, 1, 1, 3)

        self.undo_button = QtWidgets.QPushButton("Undo")
        self.undo_button.setToolTip("Ctrl+Z")
        self.redo_button = QtWidgets.QPushButton("Redo")
        self.redo_button.setToolTip("Ctrl+Shift+Z")
        self.live_check = QtWidgets.QCheckBox("Live refinement")
        self.live_check.setChecked(True)
        self.live_check.setToolTip("Strokes re-run the graph cut around them (in the compute process); the "
                                   "painted faces keep their label")
        grid.addWidget(self.undo_button, 6, 0)
        grid.addWidget(self.redo_button, 6, 1)
        grid.addWidget(self.live_check, 6, 2, 1, 2)
        self.save_button = QtWidgets.QPushButton("Save…")
        self.save_button.setToolTip("The edited labels as labelled PLY, .seg or PSB _labels.txt")
        self.dataset_button = QtWidgets.QPushButton("Add to dataset…")
        self.dataset_button.setToolTip("The mesh and its edited labels into a dataset folder (PSB layout)")
        grid.addWidget(self.save_button, 7, 0, 1, 2)
        grid.addWidget(self.dataset_button, 7, 2, 1, 2)
        self.status = QtWidgets.QLabel("")
        self.status.setWordWrap(True)
        grid.addWidget(self.status, 8, 0, 1, 4)
        self.set_active(False)

    # -- reading -----------------------------------------------------------------------------
    def tool(self) -> str:
        return next(t for t, b in self.tool_buttons.items() if b.isChecked())

    def set_tool(self, tool: str) -> None:
        self.tool_buttons[tool].setChecked(True)

    def radius_fraction(self) -> float:
        """The brush radius as a fraction of the bounding-box diagonal."""
        return self.radius_slider.value() / 1000.0

    def _show_radius(self, *_):
        self.radius_label.setText(f"{100 * self.radius_fraction():.1f}%")

    def current_label(self) -> int:
        """The chosen label's id, -1 when none."""
        item = self.label_list.currentItem()
        return -1 if item is None else int(item.data(QtCore.Qt.UserRole))

    def source(self) -> str:
        return self.source_combo.currentData() or ""

    # -- filling -----------------------------------------------------------------------------
    def set_sources(self, sources: list[tuple[str, str]]) -> None:
        """(quantity name, text) pairs the edits may start from: the one the user picked if offered, else the
        first."""
        self.source_combo.clear()
        for name, text in sources:
            self.source_combo.addItem(text, name)
        index = self.source_combo.findData(self.chosen_source) if self.chosen_source is not None else 0
        self.source_combo.setCurrentIndex(max(index, 0))

    def set_labels(self, ids, names, colours: np.ndarray, current: int) -> None:
        """The palette: label ``ids`` (k,) with their ``names`` and colours (n, 3) by id; ``current`` chosen."""
        lst = self.label_list
        lst.blockSignals(True)
        lst.clear()
        for label, name in zip(ids, names):
            item = QtWidgets.QListWidgetItem(swatch(colours[label]), name)
            item.setData(QtCore.Qt.UserRole, int(label))
            lst.addItem(item)
            if label == current:
                lst.setCurrentItem(item)
        if lst.currentItem() is None and lst.count():
            lst.setCurrentRow(0)
        lst.blockSignals(False)
        self._fill_merge_targets()

    def _fill_merge_targets(self) -> None:
        chosen = self.current_label()
        self.merge_combo.clear()
        for row in range(self.label_list.count()):
            item = self.label_list.item(row)
            label = int(item.data(QtCore.Qt.UserRole))
            if label != chosen:
                self.merge_combo.addItem(item.icon(), item.text(), label)

    def choose_label(self, label: int) -> None:
        for row in range(self.label_list.count()):
            if int(self.label_list.item(row).data(QtCore.Qt.UserRole)) == label:
                self.label_list.setCurrentRow(row)
                return

    def set_active(self, on: bool) -> None:
        """Everything but the Edit check box and the source follows the edit mode."""
        for widget in (*self.tool_buttons.values(), self.radius_slider, self.label_list, self.name_edit,
                       self.add_button, self.rename_button, self.merge_combo, self.merge_button, self.live_check,
                       self.save_button, self.dataset_button):
            widget.setEnabled(on)
        self.source_combo.setEnabled(not on)
        if not on:
            self.undo_button.setEnabled(False)
            self.redo_button.setEnabled(False)


class AddToDatasetDialog(QtWidgets.QDialog):
    """Folder, category and shape id for `sfcn_core.datasets.add_to_dataset` (not modal to the event loop:
    `accepted` starts the write)."""

    def __init__(self, parent, folder: str, category: str, shape_id: str):
        super().__init__(parent)
        self.setWindowTitle("Add to dataset")
        form = QtWidgets.QFormLayout(self)
        self.folder_edit = QtWidgets.QLineEdit(folder)
        browse = QtWidgets.QToolButton()
        browse.setText("…")
        browse.clicked.connect(self._browse)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.folder_edit, 1)
        row.addWidget(browse)
        form.addRow("Dataset folder", row)
        self.category_edit = QtWidgets.QLineEdit(category)
        self.category_edit.setToolTip("The category folder (new label names make a new category to train)")
        form.addRow("Category", self.category_edit)
        self.id_edit = QtWidgets.QLineEdit(shape_id)
        form.addRow("Shape id", self.id_edit)
        note = QtWidgets.QLabel("Writes <folder>/<category>/<id>.off and <id>_labels.txt (the PSB layout that "
                                "Train reads).")
        note.setWordWrap(True)
        form.addRow(note)
        self.buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.Ok | QtWidgets.QDialogButtonBox.Cancel)
        self.buttons.accepted.connect(self.accept)
        self.buttons.rejected.connect(self.reject)
        form.addRow(self.buttons)

    def _browse(self) -> None:
        folder = QtWidgets.QFileDialog.getExistingDirectory(self, "Dataset folder", self.folder_edit.text())
        if folder:
            self.folder_edit.setText(folder)

    def values(self) -> tuple[str, str, str]:
        return self.folder_edit.text().strip(), self.category_edit.text().strip(), self.id_edit.text().strip()
