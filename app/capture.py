"""Screenshots with options (File > Screenshot…): a resolution multiplier, the background as shown, white
or transparent, the legend and scalar bar on or off; saved as PNG (atomically) or copied to the clipboard.

`capture(viewport, CaptureOptions) -> (H, W, 3 | 4) uint8` renders the view as asked and puts it back as
it was. A multiplier k renders k x k tiles of the view (VTK's window-to-image filter), so the picture has k
times the pixels each way and the 2D props keep their place. A transparent background is drawn plain
first (a gradient is always opaque), then read with alpha: 0 where nothing was drawn.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from .export import output_path, save_qimage_png

BACKGROUND_CHOICES = ("shown", "white", "transparent")
MAX_SCALE = 4


@dataclass(frozen=True)
class CaptureOptions:
    scale: int = 1  # the resolution multiplier, 1..MAX_SCALE
    background: str = "shown"  # one of BACKGROUND_CHOICES
    legend: bool = True  # the legend and the scalar bar


def capture(viewport, options: CaptureOptions = CaptureOptions()) -> np.ndarray:
    """(H * scale, W * scale, 3) uint8 of ``viewport`` as ``options`` ask, (.., 4) with a transparent
    background. The view is as before afterwards."""
    if options.background not in BACKGROUND_CHOICES:
        raise ValueError(f"background must be one of {', '.join(BACKGROUND_CHOICES)}, got {options.background!r}")
    scale = int(min(max(options.scale, 1), MAX_SCALE))
    plotter = viewport.plotter
    props = viewport.overlay_props()
    shown = [p.GetVisibility() for p in props]
    background = viewport.background()
    window = plotter.render_window
    alpha_planes = window.GetAlphaBitPlanes()
    try:
        if not options.legend:
            for prop in props:
                prop.VisibilityOff()
        if options.background != "shown":
            viewport.set_background("white")
        if options.background == "transparent":
            window.SetAlphaBitPlanes(1)
        viewport.capture_scale = scale  # the legend and marker keep their share of the picture
        with viewport.full_detail():  # a big mesh too, at the picture's own size (not the view's proxy)
            viewport.render()
            image = plotter.screenshot(return_img=True, scale=scale,
                                       transparent_background=options.background == "transparent")
    finally:
        viewport.capture_scale = 1
        for prop, visible in zip(props, shown):
            prop.SetVisibility(visible)
        window.SetAlphaBitPlanes(alpha_planes)
        viewport.set_background(background)
        viewport.render()
    return np.ascontiguousarray(image, dtype=np.uint8)


def to_qimage(image: np.ndarray) -> QtGui.QImage:
    """A QImage holding its own copy of an (H, W, 3 | 4) uint8 image."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    h, w, channels = image.shape
    fmt = QtGui.QImage.Format_RGBA8888 if channels == 4 else QtGui.QImage.Format_RGB888
    return QtGui.QImage(image.data, w, h, channels * w, fmt).copy()


def save_png(path, image: np.ndarray):
    """Write an (H, W, 3 | 4) image as PNG to ``path`` (".png" added where missing; `ExportError` naming
    the file when its folder is missing or cannot be written); returns the path written."""
    from .export import ExportError

    path = output_path(path, "png")
    try:
        save_qimage_png(path, to_qimage(image))
    except OSError as exc:
        raise ExportError(f"{path}: cannot be written ({exc.strerror or exc})") from None
    return path


def copy_to_clipboard(image: np.ndarray) -> None:
    QtGui.QGuiApplication.clipboard().setImage(to_qimage(image))


class CaptureDialog(QtWidgets.QDialog):
    """The screenshot options with Save… and Copy. ``window``: the main window (its view, its messages)."""

    def __init__(self, window, settings):
        super().__init__(window)
        self.window_, self.settings = window, settings
        self.setWindowTitle("Screenshot")
        form = QtWidgets.QFormLayout(self)
        self.scale_spin = QtWidgets.QSpinBox()
        self.scale_spin.setRange(1, MAX_SCALE)
        self.scale_spin.setSuffix(" x")
        self.scale_spin.setValue(int(settings.value("capture/scale", 1)))
        self.background_combo = QtWidgets.QComboBox()
        for kind, text in zip(BACKGROUND_CHOICES, ("as shown", "white", "transparent")):
            self.background_combo.addItem(text, kind)
        self.background_combo.setCurrentIndex(max(self.background_combo.findData(
            str(settings.value("capture/background", "shown"))), 0))
        self.legend_check = QtWidgets.QCheckBox("Legend and colour bar")
        self.legend_check.setChecked(str(settings.value("capture/legend", True)).lower() in ("true", "1"))
        self.size_label = QtWidgets.QLabel()
        form.addRow("Resolution", self.scale_spin)
        form.addRow("Background", self.background_combo)
        form.addRow("", self.legend_check)
        form.addRow("Size", self.size_label)
        buttons = QtWidgets.QDialogButtonBox()
        self.save_button = buttons.addButton("Save…", QtWidgets.QDialogButtonBox.AcceptRole)
        self.copy_button = buttons.addButton("Copy", QtWidgets.QDialogButtonBox.ActionRole)
        buttons.addButton(QtWidgets.QDialogButtonBox.Close)
        buttons.rejected.connect(self.close)
        form.addRow(buttons)
        self.save_button.clicked.connect(self.save_dialog)
        self.copy_button.clicked.connect(self.copy)
        self.scale_spin.valueChanged.connect(self._show_size)
        self.file_dialog: QtWidgets.QFileDialog | None = None
        self._show_size()

    def options(self) -> CaptureOptions:
        return CaptureOptions(self.scale_spin.value(), self.background_combo.currentData(),
                              self.legend_check.isChecked())

    def _show_size(self, *_):
        w, h = self.window_.viewport.plotter.renderer.GetSize()
        k = self.scale_spin.value()
        self.size_label.setText(f"{w * k} x {h * k} pixels")

    def _remember(self) -> None:
        o = self.options()
        self.settings.setValue("capture/scale", o.scale)
        self.settings.setValue("capture/background", o.background)
        self.settings.setValue("capture/legend", o.legend)

    def image(self) -> np.ndarray:
        self._remember()
        return capture(self.window_.viewport, self.options())

    def copy(self) -> np.ndarray:
        image = self.image()
        copy_to_clipboard(image)
        self.window_.statusBar().showMessage(f"copied a {image.shape[1]} x {image.shape[0]} screenshot", 5000)
        return image

    def save(self, path):
        """Write the screenshot to ``path``; a failure is shown with its message. Returns the path or None."""
        from .export import ExportError

        try:
            written = save_png(path, self.image())
        except (ExportError, OSError) as exc:
            self.window_.show_error("Screenshot failed", str(exc))
            return None
        self.settings.setValue("capture/folder", str(written.parent))
        self.window_.statusBar().showMessage(f"wrote {written}", 5000)
        return written

    def save_dialog(self) -> QtWidgets.QFileDialog:
        mesh = self.window_.document.mesh
        stem = QtCore.QFileInfo(mesh.path).completeBaseName() if mesh is not None and mesh.path else "view"
        folder = str(self.settings.value("capture/folder", ""))
        start = f"{folder}/{stem}.png" if folder else f"{stem}.png"
        dialog = QtWidgets.QFileDialog(self, "Save screenshot", start, "PNG image (*.png)")
        dialog.setAcceptMode(QtWidgets.QFileDialog.AcceptSave)
        dialog.setDefaultSuffix("png")
        dialog.fileSelected.connect(self.save)
        dialog.open()
        self.file_dialog = dialog
        return dialog
