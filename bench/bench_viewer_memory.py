"""The viewer's memory over repeated open + Segment cycles: what a session that opens mesh after mesh keeps.

The real window opens the sample (human_9, 5,274 faces) and segments it with the bundled model, ten times
over, after one warm-up cycle (imports, the first render, the compute process's start, the features cache).
After each cycle (Python's garbage collected) it reads the resident set size of the viewer process and of
its compute process (/proc/PID/status VmRSS). Reported: both after the warm-up and after each of the ten
cycles, and the growth over the ten. Memory that is not given back grows with every cycle; the issue's
target is the viewer back within 50 MB of its level after ten cycles.

Run: `xvfb-run -a -s "-screen 0 1600x1000x24" .venv/bin/python bench/bench_viewer_memory.py [--cycles N]
[--mesh M]`
"""
from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mb(pid: int | None = None) -> float:
    """Resident set size in MB (1e6 bytes) of process ``pid`` (this one when None), 0 when it is gone."""
    try:
        text = Path(f"/proc/{pid or 'self'}/status").read_text()
    except OSError:
        return 0.0
    kb = next(int(line.split()[1]) for line in text.splitlines() if line.startswith("VmRSS:"))
    return kb * 1024 / 1e6


def main(argv=None) -> int:
    from sfcn_core.resources import resource_path

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", type=Path, default=resource_path("samples", "human_9.off"))
    p.add_argument("--cycles", type=int, default=10)
    args = p.parse_args(argv)
    os.environ["SFCN_CACHE_DIR"] = tempfile.mkdtemp(prefix="sfcn_bench_memory_cache_")

    from PySide6 import QtCore

    from app import compute
    from bench.qt_wait import open_window, spin_until

    app, window = open_window(os.environ["SFCN_CACHE_DIR"], (1200, 800))

    def wait(condition, timeout_s=600.0) -> None:
        try:
            spin_until(app, condition, timeout_s)
        except TimeoutError:
            raise SystemExit(f"timed out; last error: {window.last_error}") from None

    def idle() -> bool:
        return not window.busy() and window.refine_settled()

    def cycle() -> tuple[float, float]:
        window.open_mesh(args.mesh)
        wait(lambda: idle() and window.document.mesh is not None)
        wait(lambda: window.chooser.current_models() is not None)
        job = window.segment()
        if job is None:
            raise SystemExit(f"Segment did not start: {window.statusBar().currentMessage()}")
        wait(idle)
        if job.outcome != "succeeded":
            raise SystemExit(f"Segment {job.outcome}: {window.last_error}")
        for _ in range(5):
            app.processEvents()  # deleteLater runs here
        QtCore.QCoreApplication.sendPostedEvents(None, QtCore.QEvent.DeferredDelete)
        gc.collect()
        return rss_mb(), rss_mb(compute.shared_client().pid())

    viewer0, child0 = cycle()
    print(f"{args.mesh.name}: after the warm-up cycle  viewer {viewer0:7.1f} MB  compute process {child0:7.1f} MB",
          flush=True)
    viewer = child = 0.0
    for i in range(1, args.cycles + 1):
        viewer, child = cycle()
        print(f"after cycle {i:2d}                 viewer {viewer:7.1f} MB  compute process {child:7.1f} MB",
              flush=True)
    print(f"growth over {args.cycles} cycles: viewer {viewer - viewer0:+.1f} MB "
          f"({(viewer - viewer0) / args.cycles:+.1f} MB per cycle), compute process {child - child0:+.1f} MB "
          f"({(child - child0) / args.cycles:+.1f} MB per cycle)")
    window.close()
    compute.shared_client().close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
