"""`python -m app.screenshots OUT_DIR`: PNGs of the viewer's main states, for the README and for review.

Drives the real window (run it under a display, e.g. `xvfb-run -a -s "-screen 0 1600x1000x24"`; the
Makefile's `screenshots` target does). Uses the bundled models; where none is bundled yet, a small Human
model is trained first with `sfcn train` (stated in the output) so the pictures show a real segmentation.
Writes 01_segmented.png, 02_feature_field.png, 03_picked_face.png, 04_ground_truth.png, 05_training.png,
06_colours.png (a signed feature on a diverging map, percentile-clamped) and 07_isolated.png (one label shown
alone, as a legend click does).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sfcn_core.resources import resource_path

ROOT = Path(__file__).resolve().parents[1]
PSB = ROOT.parent / "shared" / "data" / "psb"
FALLBACK_TRAIN = ["--categories", "Human", "--epochs", "40", "--width", "0.25", "--work-faces", "2000"]


def _wait(app, condition, timeout_s=600.0, settle_s=0.3):
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise TimeoutError("the window did not reach the expected state in time")
        app.processEvents()
        time.sleep(0.01)
    end = time.monotonic() + settle_s
    while time.monotonic() < end:  # let the views repaint
        app.processEvents()
        time.sleep(0.01)


def _save(widget, path: Path) -> None:
    from .export import save_qimage_png

    image = widget.grab().toImage()
    save_qimage_png(path, image)
    print(f"wrote {path} ({image.width()}x{image.height()})")


def _fallback_model(out_dir: Path) -> Path:
    model_dir = out_dir / "_model"
    model = model_dir / "model.safetensors"
    if not model.exists():
        print("no bundled model: training a small Human model for the pictures (sfcn train "
              + " ".join(FALLBACK_TRAIN) + ")", flush=True)
        subprocess.run([sys.executable, "-m", "sfcn_core.cli", "train", str(PSB), "--out", str(model_dir),
                        *FALLBACK_TRAIN, "--progress", "none"], cwd=ROOT, check=True)
    return model


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.screenshots", description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--mesh", type=Path, default=resource_path("samples", "human_9.off"))
    parser.add_argument("--model", type=Path, help="model file (default: the bundled models)")
    parser.add_argument("--category", default="Human", help="the mesh's category ('' = automatic choice)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".cache"))
    # the window's settings and the training run live here, and go with it
    with tempfile.TemporaryDirectory(prefix="sfcn_screenshots_") as settings_dir:
        return _shoot(args, settings_dir)


def _shoot_controls(app, window, out: Path) -> None:
    """06_colours.png and 07_isolated.png, from a segmented window (issue #22's controls)."""
    import numpy as np

    from . import document as doc

    if "mean_curvature" in window.document.quantities:  # signed: a diverging map centred at 0
        window.document.set_current("mean_curvature")
        panel = window.colour_panel
        panel.mode_combo.setCurrentIndex(panel.mode_combo.findData("percentile"))
        _wait(app, lambda: True)
        _save(window, out / "06_colours.png")
    window.document.set_current(doc.REFINED if window.document.refined is not None else doc.PREDICTED)
    shown = window.document.quantities[window.document.current].values
    window.viewport.isolate_label(int(np.bincount(shown[shown >= 0]).argmax()))
    _wait(app, lambda: True)
    _save(window, out / "07_isolated.png")
    window.viewport.isolate_label(None)


def _shoot(args, settings_dir: str) -> int:
    """Drive the window through its states and save each; the window keeps its settings in ``settings_dir``."""
    from PySide6 import QtCore, QtWidgets

    from sfcn_core.models import bundled_model_paths

    from . import document as doc
    from .window import MainWindow

    model = args.model
    if model is None and not bundled_model_paths():
        model = _fallback_model(args.out)
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    settings = QtCore.QSettings(str(Path(settings_dir) / "settings.ini"), QtCore.QSettings.IniFormat)
    window = MainWindow(settings=settings)
    window.resize(1440, 900)
    window.show()
    if model is not None:
        window.add_model(model, remember=False)
    _wait(app, lambda: not window.busy())
    window.open_mesh(args.mesh)
    _wait(app, lambda: not window.busy() and window.document.mesh is not None)
    window.viewport.reset_camera()
    if args.category:
        window.set_category(args.category)
    job = window.segment()
    if job is None:
        raise SystemExit(f"could not start Segment: {window.last_error or 'no model'}")
    _wait(app, lambda: not window.busy() and window.refine_settled())
    if job.outcome != "succeeded":
        raise SystemExit(f"Segment failed: {window.last_error}")

    window.document.set_current(doc.REFINED)
    _wait(app, lambda: True)
    _save(window, args.out / "01_segmented.png")

    window.document.set_current(doc.AGD)
    _wait(app, lambda: True)
    _save(window, args.out / "02_feature_field.png")

    # pick the face under the middle of the view (the torso of the sample)
    window.document.set_current(doc.REFINED)
    plotter = window.viewport.plotter
    w, h = plotter.interactor.width(), plotter.interactor.height()
    face = -1
    for dy in range(0, h // 2, 10):
        face = window.viewport.pick_display(w // 2, h // 2 + dy)
        if face >= 0:
            break
    window.document.set_picked(face)
    _wait(app, lambda: True)
    _save(window, args.out / "03_picked_face.png")

    _shoot_controls(app, window, args.out)

    window.document.set_picked(-1)
    window.set_side_by_side(True)
    _wait(app, lambda: True, settle_s=0.6)
    window.viewport.reset_camera()
    window.viewport.plotter.renderer.GetActiveCamera().Zoom(1.15)
    window.viewport.render()
    _wait(app, lambda: True)
    _save(window, args.out / "04_ground_truth.png")

    dialog = window.open_training()
    dialog.resize(900, 640)
    dialog.dataset_edit.setText(str(PSB))
    dialog.fill_categories()
    dialog.set_categories(["Human"])
    dialog.epochs_spin.setValue(10)
    dialog.out_edit.setText(str(Path(settings_dir) / "training_run"))
    dialog.extra_edit.setText("--max-shapes 4 --width 0.125 --work-faces 1000")
    dialog.start()
    _wait(app, lambda: not dialog.is_running(), timeout_s=900)
    _save(dialog, args.out / "05_training.png")
    print(f"training window: {dialog.state}: {dialog.status_label.text()}")
    window.close()
    settings.sync()
    return 0


if __name__ == "__main__":
    sys.exit(main())
