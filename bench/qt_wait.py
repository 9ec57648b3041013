"""What the viewer benches share: run the Qt event loop until a condition holds (the window's jobs report
through it, so a bench that waited any other way would never see them finish)."""
from __future__ import annotations

import time


def spin_until(app, condition, timeout_s: float) -> None:
    """Process ``app``'s events until ``condition()`` is true; TimeoutError after ``timeout_s`` seconds."""
    from PySide6 import QtCore

    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise TimeoutError
        app.processEvents(QtCore.QEventLoop.AllEvents, 5)
        time.sleep(0.001)
