"""The edit mode on a 50,000-face mesh: what one brush dab costs the GUI thread, and the longest stall of the
event loop while strokes are painted and the constrained refinement runs in the compute process.

The real window segments the mesh (bundled model), enters the edit mode and paints strokes with mouse
events posted to the 3D view at 60 a second (press, moves, release over visible faces), so each dab
runs the real path: the pick, the brush's KD-tree ball, the session, the document's edited quantity and
accuracy, the view's recolouring, and a render. A QTimer ticking every 5 ms records the gaps of the event
loop meanwhile. Reported: per-dab GUI work without the render, the render per frame (one per event-loop
turn, however many dabs it shows), the event-loop gaps (the longest, the count over 100 ms), and the
refinement's seconds per request in the compute process.

Run: `xvfb-run -a -s "-screen 0 1600x1000x24" .venv/bin/python bench/bench_edit.py [--mesh M] [--strokes N]`
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PSB = ROOT.parent / "shared" / "data" / "psb"
DEFAULT_MESH = PSB / "Armadillo" / "284.off"  # 50,984 faces
TICK_MS = 5


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    p.add_argument("--strokes", type=int, default=6)
    p.add_argument("--dabs", type=int, default=25, help="mouse moves per stroke")
    args = p.parse_args(argv)
    cache = os.environ.get("SFCN_CACHE_DIR") or tempfile.mkdtemp(prefix="sfcn_bench_edit_cache_")
    os.environ["SFCN_CACHE_DIR"] = cache
    os.environ.setdefault("XDG_CACHE_HOME", tempfile.mkdtemp(prefix="sfcn_bench_edit_xdg_"))

    from PySide6 import QtCore, QtGui, QtWidgets

    from bench.qt_wait import open_window, spin_until

    app, window = open_window(tempfile.mkdtemp(), (1400, 880))

    def spin(condition):
        spin_until(app, condition, timeout_s=1800)

    spin(lambda: not window.busy())
    window.open_mesh(args.mesh)
    spin(lambda: not window.busy() and window.document.mesh is not None)
    window.segment()
    spin(lambda: not window.busy() and window.refine_settled())
    if window.document.refined is None:
        print(f"Segment failed: {window.last_error}")
        return 1
    window.edit_panel.edit_check.setChecked(True)
    editor, view, mesh = window.editor, window.viewport, window.document.mesh
    spin(lambda: editor.refinement_settled())
    widget = view.plotter.interactor
    width, height = widget.width(), widget.height()
    rng = np.random.default_rng(0)
    ratio = widget.devicePixelRatioF()

    gaps, last = [], [time.perf_counter()]

    def tick():
        now = time.perf_counter()
        gaps.append(now - last[0])
        last[0] = now

    timer = QtCore.QTimer()
    timer.setInterval(TICK_MS)
    timer.timeout.connect(tick)
    dab_seconds, render_seconds, refine_seconds = [], [], []
    drawn = []  # what each render drew: "mesh" (the full mesh, here), "proxy", "picture"
    original_move = editor.move
    render_started = [0.0]

    def timed_move(face, point):
        start = time.perf_counter()
        original_move(face, point)
        dab_seconds.append(time.perf_counter() - start)

    def render_start(*_):
        render_started[0] = time.perf_counter()

    def render_end(*_):
        render_seconds.append(time.perf_counter() - render_started[0])
        drawn.append(view.drawn)

    view.paintMoved.disconnect(editor.move)
    view.paintMoved.connect(timed_move)
    view.plotter.render_window.AddObserver("StartEvent", render_start)  # VTK's own frame start and end
    view.plotter.render_window.AddObserver("EndEvent", render_end)

    def post(kind, x, y, buttons):
        """A mouse event queued as the window system would (the event loop delivers and compresses it)."""
        pos = QtCore.QPointF(x / ratio, height - 1 - y / ratio)
        button = QtCore.Qt.LeftButton if kind != QtCore.QEvent.MouseMove else QtCore.Qt.NoButton
        event = QtGui.QMouseEvent(kind, pos, widget.mapToGlobal(pos), button, buttons, QtCore.Qt.NoModifier)
        QtWidgets.QApplication.postEvent(widget, event)

    timer.start()
    last[0] = time.perf_counter()
    done_before = 0
    for _stroke in range(args.strokes):
        for _ in range(200):  # a visible face to start from
            face = int(rng.integers(mesh.n_faces))
            x, y = view.face_display_position(face)
            if 50 < x < width * ratio - 50 and 50 < y < height * ratio - 50 and view.pick_display(x, y) == face:
                break
        editor.panel.choose_label(int(rng.choice(editor.session.visible_ids())))
        post(QtCore.QEvent.MouseButtonPress, x, y, QtCore.Qt.LeftButton)
        for k in range(args.dabs):  # a drag at 60 mouse events a second
            due = time.monotonic() + 1 / 60
            spin(lambda due=due: time.monotonic() >= due)
            post(QtCore.QEvent.MouseMove, x + 2 * k, y + k, QtCore.Qt.LeftButton)
        post(QtCore.QEvent.MouseButtonRelease, x + 2 * args.dabs, y + args.dabs, QtCore.Qt.NoButton)
        spin(lambda: not editor.stroke_open())
        spin(lambda: editor.refinement_settled() and not window.busy())
        job = window.runner.get("correct")
        if job is not None and job.outcome == "succeeded" and len(editor.session.done) > done_before:
            refine_seconds.append(job.result[2])
        done_before = len(editor.session.done)
    timer.stop()
    dab_ms, render_ms, gap_ms = (np.array(v) * 1000 for v in (dab_seconds, render_seconds, gaps))
    print(f"mesh {args.mesh.name}: {mesh.n_faces:,} faces; {args.strokes} strokes x {args.dabs} mouse moves at "
          f"60/s, brush {100 * editor.panel.radius_fraction():.1f}% of the diagonal; window "
          f"{window.width()}x{window.height()}")
    print(f"GUI work per dab (pick + brush + session + document + accuracy + recolour; {dab_ms.size} dabs): "
          f"median {np.median(dab_ms):.1f} ms, p95 {np.percentile(dab_ms, 95):.1f} ms, max {dab_ms.max():.1f} ms")
    print(f"render per frame ({render_ms.size} frames): median {np.median(render_ms):.1f} ms, p95 "
          f"{np.percentile(render_ms, 95):.1f} ms, max {render_ms.max():.1f} ms")
    kinds = {k: [ms for ms, d in zip(render_ms, drawn) if d == k] for k in dict.fromkeys(drawn)}
    print("  by what was drawn: " + "; ".join(f"{k} {len(v)} (median {np.median(v):.1f} ms)" for k, v in kinds.items())
          + f"; the full mesh's first {drawn.index('proxy') if 'proxy' in drawn else len(drawn)} frames here")
    print(f"event-loop gaps while painting and refining (tick {TICK_MS} ms): max {gap_ms.max():.1f} ms, "
          f"p99 {np.percentile(gap_ms, 99):.1f} ms, median {np.median(gap_ms):.1f} ms, over 100 ms: "
          f"{int((gap_ms > 100).sum())} of {gap_ms.size}")
    if refine_seconds:
        print(f"refinement per request in the compute process (last answer of each stroke): median "
              f"{np.median(refine_seconds):.2f} s, max {max(refine_seconds):.2f} s")
    editor.session.mark_saved()  # no question on close
    window.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
