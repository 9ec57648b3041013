"""View > Shading and view: smooth or flat shading, back-face colour, lighting, background, orthographic projection,
orientation axes and preset views, for every 3D view of the window. The choices are preferences: they
are kept in QSettings (``view/...``) and applied to each view as it is made."""
from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from .layout import window_action
from .viewport import BACKGROUNDS, LIGHTINGS, VIEW_PRESETS

DEFAULT_BACKFACE = "#c8553d"
PRESET_TEXT = {"+x": "From +&X", "-x": "From -X", "+y": "From +&Y", "-y": "From -Y", "+z": "From +&Z",
               "-z": "From -Z", "iso": "&Isometric"}
LIGHTING_TEXT = {"kit": "&Light kit", "headlight": "&Headlight", "none": "&None (flat colours)"}


def _flag(settings, key: str, default: bool) -> bool:
    return str(settings.value(key, default)).lower() in ("true", "1")


class ViewOptions(QtCore.QObject):
    """The actions of the shading and view options. ``views()`` gives the window's current 3D views."""

    def __init__(self, settings, views, window: QtWidgets.QWidget):
        super().__init__(window)
        self.settings, self.views, self.window = settings, views, window

        def action(text, shortcut=None, checkable=False, tip=None):
            return window_action(window, text, shortcut, checkable, tip)

        s = settings
        self.smooth_action = action("S&mooth shading", "Shift+S", True, "Smooth (vertex normals) or flat shading")
        self.smooth_action.setChecked(_flag(s, "view/smooth", False))
        self.backface_action = action("Colour &back faces", "Shift+B", True,
                                      "The back of the triangles in their own colour (plain surface)")
        self.backface_action.setChecked(_flag(s, "view/backface", False))
        self.backface_colour_action = action("Back-face colour…")
        self.parallel_action = action("&Orthographic", "O", True, "Parallel projection, no perspective")
        self.parallel_action.setChecked(_flag(s, "view/parallel", False))
        self.axes_action = action("Orientation &axes", "A", True, "X/Y/Z axes in the corner")
        self.axes_action.setChecked(_flag(s, "view/axes", False))
        self.background_group = QtGui.QActionGroup(self)
        self.background_actions = {}
        background = str(s.value("view/background", "dark"))
        for kind in BACKGROUNDS:
            a = action(f"{kind.capitalize()} background", checkable=True)
            a.setChecked(kind == background)
            a.triggered.connect(lambda _on=False, k=kind: self.set_background(k))
            self.background_group.addAction(a)
            self.background_actions[kind] = a
        self.lighting_group = QtGui.QActionGroup(self)
        self.lighting_actions = {}
        lighting = str(s.value("view/lighting", "kit"))
        for kind in LIGHTINGS:
            a = action(LIGHTING_TEXT[kind], checkable=True)
            a.setChecked(kind == lighting)
            a.triggered.connect(lambda _on=False, k=kind: self.set_lighting(k))
            self.lighting_group.addAction(a)
            self.lighting_actions[kind] = a
        self.preset_actions = {}
        for i, name in enumerate(VIEW_PRESETS):
            a = action(PRESET_TEXT[name], f"Ctrl+{i + 1}", tip="Look at the mesh " + PRESET_TEXT[name].replace("&", ""))
            a.triggered.connect(lambda _on=False, n=name: self.view_preset(n))
            self.preset_actions[name] = a
        self.smooth_action.toggled.connect(lambda on: self._set("view/smooth", on))
        self.backface_action.toggled.connect(lambda on: self._set("view/backface", on))
        self.parallel_action.toggled.connect(lambda on: self._set("view/parallel", on))
        self.axes_action.toggled.connect(lambda on: self._set("view/axes", on))
        self.backface_colour_action.triggered.connect(self.choose_backface_colour)
        self.colour_dialog: QtWidgets.QColorDialog | None = None

    def add_to(self, menu: QtWidgets.QMenu) -> None:
        """Add the options to ``menu`` (the window's View menu) as a section and two submenus."""
        menu.addSeparator()
        for a in (self.smooth_action, self.backface_action, self.backface_colour_action, self.parallel_action,
                  self.axes_action):
            menu.addAction(a)
        lightings = menu.addMenu("&Lighting")
        for a in self.lighting_actions.values():
            lightings.addAction(a)
        backgrounds = menu.addMenu("Back&ground")
        for a in self.background_actions.values():
            backgrounds.addAction(a)
        presets = menu.addMenu("&Views")
        for a in self.preset_actions.values():
            presets.addAction(a)

    def backface_colour(self) -> str:
        return str(self.settings.value("view/backface_colour", DEFAULT_BACKFACE))

    def apply(self, view) -> None:
        """Give ``view`` (a `Viewport`) the current options."""
        view.set_smooth_shading(self.smooth_action.isChecked())
        view.set_backface_colour(self.backface_colour() if self.backface_action.isChecked() else None)
        view.set_background(self.current_background())
        view.set_lighting(self.current_lighting())
        view.set_orientation_axes(self.axes_action.isChecked())
        view.set_parallel_projection(self.parallel_action.isChecked())

    def apply_all(self) -> None:
        for view in self.views():
            self.apply(view)

    def current_background(self) -> str:
        return next((k for k, a in self.background_actions.items() if a.isChecked()), "dark")

    def current_lighting(self) -> str:
        return next((k for k, a in self.lighting_actions.items() if a.isChecked()), "kit")

    def set_lighting(self, kind: str) -> None:
        self.lighting_actions[kind].setChecked(True)
        self._set("view/lighting", kind)

    def _set(self, key: str, value) -> None:
        self.settings.setValue(key, value)
        self.apply_all()

    def set_background(self, kind: str) -> None:
        self.background_actions[kind].setChecked(True)
        self._set("view/background", kind)

    def view_preset(self, name: str) -> None:
        """The main view (the others share its camera) looks from ``name`` (`VIEW_PRESETS`)."""
        views = self.views()
        if views:
            views[0].view_preset(name)

    def choose_backface_colour(self) -> QtWidgets.QColorDialog:
        """A colour dialog (not blocking); choosing a colour turns the back-face colour on."""
        dialog = QtWidgets.QColorDialog(QtGui.QColor(self.backface_colour()), self.window)
        dialog.setWindowTitle("Back-face colour")

        def chosen(colour: QtGui.QColor) -> None:
            self.settings.setValue("view/backface_colour", colour.name())
            if self.backface_action.isChecked():
                self.apply_all()
            else:
                self.backface_action.setChecked(True)

        dialog.colorSelected.connect(chosen)
        dialog.open()
        self.colour_dialog = dialog
        return dialog
