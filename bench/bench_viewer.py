"""The viewer's event loop during a Segment run on a 50,000-face mesh: the longest stall of the GUI thread.

A QTimer fires every 5 ms on the GUI thread and records the gaps between its ticks while the real window
runs Segment (features, pyramid, network, graph cut in the worker thread, then the result shown). A gap
well above 5 ms is time the GUI could not react (rotation would stutter). Reported: the longest gap, the
99th percentile, the count of gaps over 50 and 100 ms, and where the longest one happened (during the
worker's run, or while the result was being shown). A second pass also rotates the camera every tick
(a render per tick) to show what a user dragging the mesh sees: frame intervals.

Run: `xvfb-run -a -s "-screen 0 1600x1000x24" .venv/bin/python bench/bench_viewer.py [--mesh M] [--model M]`
(the Makefile's `bench` target runs it under `xvfb-run` when there is no display). The features cache is a
fresh temporary folder, so every stage really runs.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PSB = ROOT.parent / "shared" / "data" / "psb"
DEFAULT_MESH = PSB / "Armadillo" / "284.off"  # 50,984 faces
TICK_MS = 5


def _percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))] if values else 0.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    p.add_argument("--model", type=Path, help="model file (default: bundled, else a tiny one trained here)")
    p.add_argument("--no-rotate", action="store_true", help="skip the second pass with rotation")
    args = p.parse_args(argv)
    cache = tempfile.mkdtemp(prefix="sfcn_bench_viewer_cache_")
    os.environ["SFCN_CACHE_DIR"] = cache
    os.environ.setdefault("XDG_CACHE_HOME", cache)

    from sfcn_core.models import bundled_model_paths

    model = args.model
    if model is None and not bundled_model_paths():
        model = Path(cache) / "model" / "model.safetensors"
        print("no bundled model: training a tiny one (its accuracy does not matter here)", flush=True)
        subprocess.run([sys.executable, "-m", "sfcn_core.cli", "train", str(PSB), "--categories", "Armadillo",
                        "--max-shapes", "2", "--epochs", "1", "--width", "0.25", "--work-faces", "1000",
                        "--out", str(model.parent), "--progress", "none"], cwd=ROOT, check=True,
                       env={**os.environ, "SFCN_CACHE_DIR": str(Path(cache) / "training_cache")})  # keep the run cold

    from PySide6 import QtCore

    from bench.qt_wait import open_window, spin_until

    app, window = open_window(cache, (1400, 880))
    if model is not None:
        window.add_model(model, remember=False)

    def spin(condition):
        spin_until(app, condition, timeout_s=900)

    spin(lambda: not window.busy())  # the model is loaded and the compute process is warm, as in use
    window.open_mesh(args.mesh)
    spin(lambda: not window.busy() and window.document.mesh is not None)
    settle = time.monotonic() + 1.5  # the first render of the new mesh happens here, not in the measurement
    spin(lambda: time.monotonic() > settle)
    mesh = window.document.mesh
    print(f"mesh: {args.mesh} ({mesh.n_faces:,} faces); model: {window.current_model_path()}")

    def run(rotate: bool):
        gaps, marks = [], []
        state = {"last": time.perf_counter(), "phase": "worker"}
        camera = window.viewport.plotter.renderer.GetActiveCamera()

        def tick():
            now = time.perf_counter()
            gaps.append((now - state["last"]) * 1000)
            marks.append(state["phase"])
            state["last"] = now
            if rotate:
                camera.Azimuth(2)
                window.viewport.plotter.render()

        timer = QtCore.QTimer()
        timer.setTimerType(QtCore.Qt.PreciseTimer)
        timer.setInterval(TICK_MS)
        timer.timeout.connect(tick)
        job = window.segment()
        assert job is not None
        job.succeeded.connect(lambda _r: state.update(phase="showing"))
        started = time.perf_counter()
        state["last"] = started
        timer.start()
        loop = QtCore.QEventLoop()
        job.done.connect(loop.quit)
        loop.exec()
        # the result is shown inside the succeeded slot; keep ticking a little to catch the repaint
        end = time.perf_counter() + 0.5
        while time.perf_counter() < end:
            app.processEvents(QtCore.QEventLoop.AllEvents, 5)
        timer.stop()
        total = time.perf_counter() - started
        if job.outcome != "succeeded":
            raise SystemExit(f"Segment {job.outcome}: {window.last_error}")
        worst = max(range(len(gaps)), key=gaps.__getitem__)
        settle = time.monotonic() + 1.0
        spin(lambda: time.monotonic() > settle)
        return gaps, marks[worst], total, dict(window.stage_seconds)

    gaps, where, total, stages = run(rotate=False)
    print(f"Segment run (cold cache) {total:.2f} s; stages " + ", ".join(f"{k} {v:.2f}s" for k, v in stages.items()))
    print(f"event loop, idle view: ticks {len(gaps)}, longest gap {max(gaps):.1f} ms ({where}), "
          f"p99 {_percentile(gaps, 99):.1f} ms, median {_percentile(gaps, 50):.1f} ms, "
          f"gaps > 50 ms: {sum(g > 50 for g in gaps)}, > 100 ms: {sum(g > 100 for g in gaps)}")
    if not args.no_rotate:
        gaps, where, total, _ = run(rotate=True)
        print(f"rotating every tick (warm cache, run {total:.2f} s): frames {len(gaps)}, "
              f"median frame interval {_percentile(gaps, 50):.1f} ms, p99 {_percentile(gaps, 99):.1f} ms, "
              f"longest {max(gaps):.1f} ms ({where})")
    window.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
