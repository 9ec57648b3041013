"""Help > Controls: every mouse control of the 3D view and every key of the window, in one page. The
keys are read from the window's actions, so the page lists what the shortcuts are, not what they were."""
from __future__ import annotations

import html

from PySide6 import QtCore, QtGui, QtWidgets

MOUSE_CONTROLS = (
    ("Left-drag", "rotate the camera about its focal point"),
    ("Shift + left-drag, right-drag, middle-drag", "pan"),
    ("Wheel, Shift/Ctrl + right-drag", "zoom"),
    ("Ctrl + left-drag", "spin about the viewing direction"),
    ("Click on the surface", "pick the face: its values in the Picked face panel"),
    ("Click on empty space", "deselect"),
    ("Double-click on the surface", "turn about that point from now on (recentre)"),
    ("Click on a legend entry", "show that label alone; click it again to show all"),
    ("Drag the histogram's edges (Colours panel)", "set the colour range"),
    ("Drop mesh or label files on the window", "open them"),
    ("Left-drag in the edit mode (Edit > Edit labels)", "paint with the brush, or erase (Alt + left-drag rotates)"),
    ("Click in the edit mode with Fill", "fill the part under the cursor with the chosen label"),
)


def key_controls(window: QtWidgets.QWidget) -> list[tuple[str, str]]:
    """(shortcut, action text) of every action of ``window`` that has a shortcut, in shortcut order."""
    rows = []
    for action in window.actions():
        for shortcut in action.shortcuts():
            if not shortcut.isEmpty():
                rows.append((shortcut.toString(QtGui.QKeySequence.NativeText),
                             action.text().replace("&", "").rstrip("…")))
    return sorted(set(rows), key=lambda row: (len(row[0]), row[0]))


def controls_html(window: QtWidgets.QWidget) -> str:
    def table(title, rows):
        body = "".join(f"<tr><td><b>{html.escape(a)}</b>&nbsp;&nbsp;</td><td>{html.escape(b)}</td></tr>"
                       for a, b in rows)
        return f"<h3>{title}</h3><table cellspacing='3'>{body}</table>"

    return table("Mouse, in the 3D view", MOUSE_CONTROLS) + table("Keys", key_controls(window))


def show_controls(window: QtWidgets.QWidget) -> QtWidgets.QDialog:
    """The Controls page as a dialog that does not block (returned, for tests)."""
    dialog = QtWidgets.QDialog(window)
    dialog.setWindowTitle("Controls")
    layout = QtWidgets.QVBoxLayout(dialog)
    text = QtWidgets.QTextBrowser()
    text.setHtml(controls_html(window))
    layout.addWidget(text)
    buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.Close)
    buttons.rejected.connect(dialog.close)
    layout.addWidget(buttons)
    dialog.resize(520, 600)
    dialog.setAttribute(QtCore.Qt.WA_DeleteOnClose, False)
    dialog.show()
    return dialog
