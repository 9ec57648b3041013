"""What the GUI tests share: the real main window on a throw-away settings file, and waiting until it is idle."""
from __future__ import annotations

from PySide6 import QtCore, QtWidgets

from app.window import MainWindow

WAIT_MS = 180_000


def settings_file(tmp_path) -> QtCore.QSettings:
    """A throw-away settings file: the tests never touch the user's QSettings."""
    return QtCore.QSettings(str(tmp_path / "settings.ini"), QtCore.QSettings.IniFormat)


def open_window(qtbot, settings: QtCore.QSettings) -> MainWindow:
    """The main window, shown and exposed, sized to fit pytest-xvfb's 800x600 screen."""
    window = MainWindow(settings=settings)
    window.resize(790, 580)
    qtbot.addWidget(window)
    window.show()
    qtbot.waitExposed(window)
    return window


def wait_idle(qtbot, window: MainWindow, timeout: int = WAIT_MS) -> None:
    """Until no job runs and no graph cut is pending, then the queued events."""
    qtbot.waitUntil(lambda: not window.busy() and window.refine_settled(), timeout=timeout)
    QtWidgets.QApplication.processEvents()


def open_and_wait(qtbot, window: MainWindow, path) -> MainWindow:
    """``window`` once the mesh file ``path`` is open and every job ended (fails with the window's error
    when it did not open)."""
    window.open_mesh(path)
    wait_idle(qtbot, window)
    assert window.document.mesh is not None, window.last_error
    return window


def segment_and_wait(qtbot, window: MainWindow):
    """Segment the open mesh once the chosen model is loaded and wait until every job ended; the Segment
    job, which succeeded (fails with the window's error otherwise)."""
    qtbot.waitUntil(lambda: window.chooser.current_models() is not None, timeout=WAIT_MS)
    job = window.segment()
    wait_idle(qtbot, window)
    assert job is not None and job.outcome == "succeeded", window.last_error
    return job
