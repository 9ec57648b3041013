"""`sfcn-viewer [MESH] [--labels FILE] [--model M]`: the desktop viewer. With no mesh the bundled sample opens."""
from __future__ import annotations

import argparse
import os
import sys


def build_parser() -> argparse.ArgumentParser:
    from sfcn_core import __version__

    p = argparse.ArgumentParser(prog="sfcn-viewer", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    p.add_argument("mesh", nargs="?", help="mesh file (OFF, OBJ, PLY, STL, GLB); default: the bundled sample")
    p.add_argument("--labels", help="ground-truth label file (PSB _labels.txt, .seg, labelled PLY, MeshCNN .eseg)")
    p.add_argument("--model", help="model file (.safetensors) to add to the picker and choose")
    p.add_argument("--segment", action="store_true", help="run Segment as soon as the mesh is open")
    return p


SETTINGS_ENV = "SFCN_VIEWER_SETTINGS"  # an INI file to use instead of the user's settings (tests, kiosks)
last_window = None  # the window of the latest `main` call, for tests


def _settings():
    from PySide6 import QtCore

    path = os.environ.get(SETTINGS_ENV)
    if path:
        return QtCore.QSettings(path, QtCore.QSettings.IniFormat)
    return QtCore.QSettings("sfcn", "sfcn-viewer")


def launch(argv=None):
    """Parse the command line, make the application if needed, show the window and start opening the
    mesh (and model, labels). Returns the window; `main` then runs the event loop."""
    global last_window
    args = build_parser().parse_args(argv)
    from PySide6 import QtGui, QtWidgets

    from .window import ICON, SAMPLE, MainWindow

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    app.setApplicationName("sfcn-viewer")
    if ICON.exists():
        app.setWindowIcon(QtGui.QIcon(str(ICON)))
    window = MainWindow(settings=_settings())
    last_window = window
    if args.model:
        window.add_model(args.model)
    window.show()
    job = window.open_mesh(args.mesh or SAMPLE, labels_path=args.labels)
    if args.segment and job is not None:
        job.succeeded.connect(lambda _loaded: window.segment())
    return window


def main(argv=None) -> int:
    window = launch(argv)
    from PySide6 import QtWidgets

    return QtWidgets.QApplication.instance().exec() if window is not None else 1


if __name__ == "__main__":
    sys.exit(main())
