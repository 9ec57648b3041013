"""What the viewer benches share: the main window on a settings file of the bench's own, and running the
Qt event loop until a condition holds (the window's jobs report through it, so a bench that waited any
other way would never see them finish)."""
from __future__ import annotations

import time
from pathlib import Path


def open_window(settings_dir, size: tuple[int, int] = (1400, 880)):
    """(QApplication, the viewer's main window) with its settings in ``settings_dir``/settings.ini (never the
    user's), resized to ``size`` and shown; the application is made when there is none yet."""
    from PySide6 import QtCore, QtWidgets

    from app.window import MainWindow

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    settings = QtCore.QSettings(str(Path(settings_dir) / "settings.ini"), QtCore.QSettings.IniFormat)
    window = MainWindow(settings=settings)
    window.resize(*size)
    window.show()
    return app, window


def spin_until(app, condition, timeout_s: float) -> None:
    """Process ``app``'s events until ``condition()`` is true; TimeoutError after ``timeout_s`` seconds."""
    from PySide6 import QtCore

    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise TimeoutError
        app.processEvents(QtCore.QEventLoop.AllEvents, 5)
        time.sleep(0.001)
