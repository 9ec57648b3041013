"""The window's layout: each side panel in a dock of its own (move, float, stack or close it), a toolbar, and
the window's geometry, dock and toolbar state and the folders last used, kept in QSettings between runs."""
from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

PANEL_MIN_WIDTH = 390
LAYOUT_VERSION = 2  # bump when the docks change, so an old saved state is not applied to new docks


def window_action(window: QtWidgets.QWidget, text: str, shortcut=None, checkable: bool = False,
                  tip: str | None = None) -> QtGui.QAction:
    """A QAction of ``window`` (added to it, so its shortcut works wherever the focus is), with an optional
    shortcut, check state and status tip: the one way the window and its option groups make actions."""
    action = QtGui.QAction(text, window)
    if shortcut:
        action.setShortcut(QtGui.QKeySequence(shortcut))
    action.setCheckable(checkable)
    if tip:
        action.setStatusTip(tip)
    window.addAction(action)
    return action


def dock_panels(window: QtWidgets.QMainWindow, panels, fitted=()) -> dict[str, QtWidgets.QDockWidget]:
    """One QDockWidget per (name, title, widget) of ``panels``, stacked in the right dock area in that order;
    each holds its panel in a scroll area (a short window scrolls a panel, it never squeezes it). The
    ``fitted`` ones keep the height their panel asks for (the window is at least that tall) and the others
    share the rest (Qt would share the height evenly, scrolling every panel). Returns name -> dock
    (objectName ``dock_<name>``, what saveState keys them by)."""
    docks = {}
    for name, title, widget in panels:
        if isinstance(widget, QtWidgets.QGroupBox):
            widget.setTitle("")  # the dock's title says it
        scroll = QtWidgets.QScrollArea()
        scroll.setWidget(widget)
        scroll.setWidgetResizable(True)
        scroll.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarAlwaysOff)
        scroll.setFrameShape(QtWidgets.QFrame.NoFrame)
        scroll.setMinimumWidth(PANEL_MIN_WIDTH)
        if name in fitted:  # its height hint is its least height; extra height goes to the others
            scroll.setSizePolicy(QtWidgets.QSizePolicy.Expanding, QtWidgets.QSizePolicy.Minimum)
        dock = QtWidgets.QDockWidget(title, window)
        dock.setObjectName(f"dock_{name}")
        dock.setWidget(scroll)
        window.addDockWidget(QtCore.Qt.RightDockWidgetArea, dock, QtCore.Qt.Vertical)
        docks[name] = dock
    return docks


def make_toolbar(window: QtWidgets.QMainWindow, actions) -> QtWidgets.QToolBar:
    """A toolbar of ``actions`` (None: a separator) at the top of the window, text beside no icons."""
    bar = QtWidgets.QToolBar("Toolbar", window)
    bar.setObjectName("toolbar")
    bar.setToolButtonStyle(QtCore.Qt.ToolButtonTextOnly)
    for action in actions:
        bar.addSeparator() if action is None else bar.addAction(action)
    window.addToolBar(QtCore.Qt.TopToolBarArea, bar)
    return bar


def save_layout(window: QtWidgets.QMainWindow, settings) -> None:
    settings.setValue("window/geometry", window.saveGeometry())
    settings.setValue("window/state", window.saveState(LAYOUT_VERSION))


def restore_layout(window: QtWidgets.QMainWindow, settings) -> bool:
    """Put the window, docks and toolbar back as last saved; False where nothing (usable) was saved."""
    geometry, state = settings.value("window/geometry"), settings.value("window/state")
    restored = False
    if isinstance(geometry, QtCore.QByteArray) and not geometry.isEmpty():
        restored = window.restoreGeometry(geometry)
    if isinstance(state, QtCore.QByteArray) and not state.isEmpty():
        restored = window.restoreState(state, LAYOUT_VERSION) and restored
    return restored


def remember_folder(settings, kind: str, path) -> None:
    """The folder of ``path`` is where the next ``kind`` ("mesh", "labels", "model") dialog starts."""
    settings.setValue(f"folders/{kind}", str(Path(path).resolve().parent))


def last_folder(settings, kind: str) -> str:
    """The folder last used for ``kind``, "" when none or it is gone."""
    folder = str(settings.value(f"folders/{kind}", "") or "")
    return folder if folder and Path(folder).is_dir() else ""
