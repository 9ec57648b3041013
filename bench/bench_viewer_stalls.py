"""The viewer's longest GUI stall while loading and segmenting, and how fast a superseded cut is cancelled.

The real window runs under an X server (xvfb-run). A QTimer ticks every 10 ms on the GUI thread and the
largest gap between ticks is the longest time the GUI could not react. Measured per mesh:

- loading: from `open_mesh` until the mesh is shown (its first render included) and one second more, in a
  window that showed the small sample before (a window's first mesh also compiles its shaders);
- segmenting: from Segment until its result is shown, and half a second more;
- per mesh, a superseded cut: the slider moved to a slow value, the cut running for 0.3 s, then moved
  again; the time from the new value to the old cut's job ending cancelled, and (`compute.ComputeClient.
  cancel_seconds`) from the cancel reaching the request to the compute process's "cancelled" answer;
- closing the window during a slow cut: how long `close()` takes.

Default meshes: PSB Armadillo 284 (50,984 faces) and PSB Armadillo 296 subdivided three times (2,026,240
faces), written under .tmp/ on first use (never committed). The features cache is a fresh temporary folder.
Mesa's shader cache (software OpenGL compiles each kind of draw's shaders once per machine and keeps them
on disk) is a new folder, filled first by a separate process that opens and segments the first mesh: what
every session after a user's first finds. ``--cold-shaders`` leaves it empty: the first session on a machine.
Memory over open + Segment cycles is bench/bench_viewer_memory.py's (``--memory`` runs it after this).
``--loader-steps MESH`` times the loader's steps alone on a thread and says how long each froze the other.
``--edit-renders MESH`` times the GUI thread's renders in edit mode (the full mesh drawn here against the proxy).

Run: `xvfb-run -a -s "-screen 0 1600x1000x24" .venv/bin/python bench/bench_viewer_stalls.py [--mesh M ...]
[--memory] [--cold-shaders]`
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
TICK_MS = 10
WARM_UP_MESH = ROOT / "resources" / "samples" / "human_9.off"
SLOW_VALUES = (65, 75)  # slider positions: smoothness 12 and 30, cuts of seconds on the 50k mesh


def big_mesh() -> Path:
    """PSB Armadillo 296 (31,660 faces) subdivided three times: 2,026,240 faces, as OFF under .tmp/."""
    path = ROOT / ".tmp" / "armadillo296_x64.off"
    if path.exists():
        return path
    import numpy as np

    from sfcn_core.prepare import subdivide
    from sfcn_core.read_mesh import load_mesh

    mesh = load_mesh(PSB / "Armadillo" / "296.off")
    for _ in range(3):
        mesh = subdivide(mesh)
    path.parent.mkdir(exist_ok=True)
    with open(path, "w") as f:
        f.write(f"OFF\n{mesh.n_vertices} {mesh.n_faces} 0\n")
        np.savetxt(f, mesh.vertices, fmt="%.7g")
        np.savetxt(f, np.c_[np.full(mesh.n_faces, 3), mesh.faces], fmt="%d")
    return path


def queued_seconds() -> float:
    """The calling thread's time so far runnable but waiting for a core (the scheduler's run-queue wait,
    /proc/thread-self/schedstat; 0 where the kernel does not say). A stall that is mostly this is the
    machine's load, not the viewer's work nor the GIL."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return 0.0


class StallMeter:
    """Gaps between the ticks of a 10 ms timer on the GUI thread while running, and the time VTK spent
    rendering inside each gap (software OpenGL draws on the GUI thread: a render of a big mesh is a stall
    no job can avoid), so the longest stall is also given without its renders, and the GUI thread's own CPU
    time in the longest gap (little of it: the thread waited, for the GIL or, on a loaded machine, a core)."""

    def __init__(self):
        from PySide6 import QtCore

        self.ticks: list[float] = []
        self.cpu: list[float] = []
        self.queued: list[float] = []
        self.renders: list[tuple[float, float]] = []
        self._render_start = None
        self._timer = QtCore.QTimer()
        self._timer.setTimerType(QtCore.Qt.PreciseTimer)
        self._timer.setInterval(TICK_MS)
        self._timer.timeout.connect(self._tick)

    def _tick(self):
        self.ticks.append(time.perf_counter())
        self.cpu.append(time.thread_time())  # the GUI thread's own CPU time: busy, or waiting (GIL, scheduler)
        self.queued.append(queued_seconds())

    def watch(self, render_window) -> None:
        def observe(_obj, event):
            if event == "StartEvent":
                self._render_start = time.perf_counter()
            elif self._render_start is not None:
                self.renders.append((self._render_start, time.perf_counter()))
                self._render_start = None

        render_window.AddObserver("StartEvent", observe)
        render_window.AddObserver("EndEvent", observe)

    def start(self):
        self.ticks, self.cpu, self.queued, self.renders = [], [], [], []
        self._tick()
        self._timer.start()

    def stop(self) -> str:
        self._timer.stop()
        self._tick()  # a render after the last tick counts too
        ticks = self.ticks
        if len(ticks) < 2:
            return "no ticks"
        gaps, outside = [], []
        for a, b in zip(ticks[:-1], ticks[1:]):
            rendering = sum(max(0.0, min(b, r1) - max(a, r0)) for r0, r1 in self.renders if r1 > a and r0 < b)
            gaps.append((b - a) * 1000)
            outside.append((b - a - rendering) * 1000)
        longest = max(range(len(gaps)), key=gaps.__getitem__)
        busy = (self.cpu[longest + 1] - self.cpu[longest]) * 1000
        queued = (self.queued[longest + 1] - self.queued[longest]) * 1000
        ordered = sorted(gaps)
        p99 = ordered[min(len(ordered) - 1, int(0.99 * (len(ordered) - 1)))]
        render_ms = [(r1 - r0) * 1000 for r0, r1 in self.renders]
        return (f"longest stall {gaps[longest]:6.0f} ms (of it rendering {gaps[longest] - outside[longest]:5.0f} ms, "
                f"GUI thread on a CPU {busy:5.0f} ms, runnable waiting for a core {queued:5.0f} ms), "
                f"longest without renders {max(outside):5.0f} ms, p99 {p99:5.0f} ms, gaps > 100 ms: "
                f"{sum(g > 100 for g in gaps)}, > 250 ms: {sum(g > 250 for g in gaps)}; renders {len(render_ms)}, "
                f"longest {max(render_ms, default=0):.0f} ms")


# GUI-thread handlers timed by ``--trace`` (module, class, method): where a stall's time goes
TRACED = [
    ("app.window", "MainWindow", m) for m in ("_on_mesh_loaded", "_on_mesh_changed", "_on_segmented",
                                              "_on_current_changed", "_update_enabled", "_refresh_compare")
] + [
    ("app.document", "Document", m) for m in ("set_mesh", "set_segmentation", "set_refined", "set_current",
                                              "_update_comparison")
] + [
    ("app.viewport", "Viewport", m) for m in ("set_mesh", "show_quantity", "_array_for", "_place_legend",
                                              "_render_now", "highlight_face")
] + [
    ("app.refine", "RefineController", "set_segmentation"), ("app.panels", "DisplayPanel", "set_quantities"),
    ("app.panels", "PickPanel", "show_face"), ("app.panels", "GroundTruthPanel", "show_comparison"),
    ("app.colour_panel", "ColourController", "show"),
]


class Trace:
    """Wall time of each call of the `TRACED` handlers on the GUI thread (nested calls are counted in
    their callers too), kept while ``on``; `report` lists the calls inside a stall."""

    def __init__(self):
        import importlib
        import threading

        self.calls: list[tuple[float, float, str, int]] = []  # (start, end, name, depth)
        self.on = False
        self._depth = 0
        gui = threading.get_ident()
        for module, cls, name in TRACED:
            owner = getattr(importlib.import_module(module), cls, None)
            fn = getattr(owner, name, None)
            if fn is None:
                continue

            def wrapped(*args, _fn=fn, _label=f"{cls}.{name}", **kwargs):
                if not self.on or threading.get_ident() != gui:
                    return _fn(*args, **kwargs)
                start, depth = time.perf_counter(), self._depth
                self._depth += 1
                try:
                    return _fn(*args, **kwargs)
                finally:
                    self._depth -= 1
                    self.calls.append((start, time.perf_counter(), _label, depth))

            setattr(owner, name, wrapped)

    def report(self, meter: StallMeter, top: int = 3) -> str:
        """The calls that overlap each of the ``top`` longest gaps of ``meter``, longest first."""
        ticks = meter.ticks
        gaps = sorted(((b - a, a, b) for a, b in zip(ticks[:-1], ticks[1:])), reverse=True)[:top]
        lines = []
        for length, a, b in gaps:
            inside = [(e - s, n, d) for s, e, n, d in self.calls if e > a and s < b and e - s > 0.002]
            renders = sum(min(b, r1) - max(a, r0) for r0, r1 in meter.renders if r1 > a and r0 < b)
            parts = ", ".join(f"{'  ' * d}{n} {t * 1000:.0f}" for t, n, d in sorted(inside, key=lambda x: -x[0])[:8])
            lines.append(f"    gap {length * 1000:6.0f} ms (VTK render {renders * 1000:.0f} ms): {parts or '-'}")
        return "\n".join(lines)


def shows_full(viewport) -> bool:
    """The view shows the full mesh (a viewer that draws every mesh on the GUI thread: once it rendered)."""
    return viewport.showing_full() if hasattr(viewport, "showing_full") else True


class FirstShown:
    """When the view first drew the preview, the proxy, and the full mesh (on the GUI thread or the
    worker's picture), in seconds from ``started``."""

    def __init__(self, viewport, started: float):
        self.at: dict[str, float] = {}
        self._viewport, self._started = viewport, started
        self._tag = viewport.plotter.render_window.AddObserver("EndEvent", self._seen)

    def _seen(self, *_):
        self.at.setdefault(getattr(self._viewport, "drawn", "mesh"), time.perf_counter() - self._started)

    def __str__(self):
        self._viewport.plotter.render_window.RemoveObserver(self._tag)
        return ", ".join(f"{kind} shown at {self.at[kind]:.1f} s" for kind in ("preview", "proxy", "picture", "mesh")
                         if kind in self.at)


class Watchdog:
    """A thread that looks, every 20 ms, whether the GUI thread's timer is late by more than ``late_ms``,
    and if so notes where every Python thread is, the GUI thread too (it runs only when it gets the GIL, so
    what it sees is the code that held the GIL, or the line right after the call that did; the GUI thread's
    own line is the call it is blocked in when it is not waiting for the GIL)."""

    def __init__(self, meter: StallMeter, late_ms: float = 150.0):
        import threading

        self.meter, self.late = meter, late_ms / 1000
        self.seen: dict[str, int] = {}
        self._stop = threading.Event()
        self._gui = threading.get_ident()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        import sys
        import threading
        import traceback

        noted_for = None
        while not self._stop.wait(0.02):
            ticks = self.meter.ticks
            try:
                if not ticks or not self.meter._timer.isActive():
                    continue
            except RuntimeError:  # the application is gone
                return
            last = ticks[-1]
            if time.perf_counter() - last < self.late or noted_for == last:
                continue
            noted_for = last
            for ident, frame in sys._current_frames().items():
                if ident == threading.get_ident():
                    continue
                stack = traceback.extract_stack(frame)[-3:]
                where = " < ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in reversed(stack))
                where = ("the GUI thread itself at " if ident == self._gui else "another thread at ") + where
                self.seen[where] = self.seen.get(where, 0) + 1

    def report(self) -> str:
        seen, self.seen = self.seen, {}
        top = sorted(seen.items(), key=lambda kv: -kv[1])[:6]
        return "\n".join(f"    late GUI, {where} ({n}x)" for where, n in top)


def loader_steps(path: Path) -> None:
    """Each step of the viewer's loader (`app.tasks.load_mesh`) run on a thread while this thread wakes every
    2 ms: the step's time and the longest this thread waited (a step that holds the GIL freezes the GUI)."""
    import threading

    from app.proxy import make_proxy
    from app.viewport import make_polydata
    from sfcn_core.read_mesh import load_mesh

    def probe(name, fn):
        done, out, gaps = threading.Event(), {}, [0.0]

        def work():
            started = time.perf_counter()
            out["result"] = fn()
            out["seconds"] = time.perf_counter() - started
            done.set()

        thread = threading.Thread(target=work)
        last = time.perf_counter()
        thread.start()
        while not done.is_set():
            time.sleep(0.002)
            now = time.perf_counter()
            gaps.append(now - last)
            last = now
        thread.join()
        print(f"  {name:34s} {out['seconds'] * 1000:7.0f} ms, longest wait of the other thread "
              f"{max(gaps) * 1000:6.0f} ms", flush=True)
        return out["result"]

    print(f"loader steps on {path.name}:")
    mesh = probe("read", lambda: load_mesh(path))
    probe("edges (Mesh.edges, face_edges)", lambda: mesh.edges)
    probe("face adjacency", lambda: mesh.face_adjacency)
    probe("components (Mesh.n_components)", lambda: mesh.n_components)
    probe("face areas", lambda: mesh.face_areas)
    probe("PolyData", lambda: make_polydata(mesh))
    probe("proxy (app.proxy.make_proxy)", lambda: make_proxy(mesh.vertices, mesh.faces))


def edit_renders(path: Path, repeats: int = 6) -> None:
    """The GUI thread's render times in edit mode on ``path`` (a big mesh): the full mesh drawn here (up to
    `viewport.PAINT_DIRECT_FACES` faces) against the proxy (the limit set to 0): a render after a small
    camera turn and after a brush dab (one `Editor.paint` of the PAINT tool at the view's centre)."""
    import statistics

    from PySide6 import QtCore, QtWidgets

    from app import viewport as viewport_module
    from app.editing import PAINT
    from app.window import MainWindow
    from bench.qt_wait import spin_until

    cache = tempfile.mkdtemp(prefix="sfcn_bench_edit_renders_")
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    w = MainWindow(settings=QtCore.QSettings(str(Path(cache) / "settings.ini"), QtCore.QSettings.IniFormat))
    w.resize(1400, 880)
    w.show()
    w.open_mesh(path)
    spin_until(app, lambda: not w.busy() and w.document.mesh is not None and shows_full(w.viewport), 1800.0)
    view = w.viewport
    w.docks["edit"].show()
    w.editor.set_active(True)
    spin_until(app, lambda: not w.busy(), 600.0)
    size = view.plotter.interactor.size()
    face, point = view.pick_point(size.width() // 2, size.height() // 2)
    if face < 0:
        raise SystemExit("no face at the view's centre")
    limit = viewport_module.PAINT_DIRECT_FACES
    for direct in (True, False):
        viewport_module.PAINT_DIRECT_FACES = limit if direct else 0
        timed = {"first": [], "camera": [], "dab": []}

        def render(kind, timed=timed):
            started = time.perf_counter()
            view.render()
            timed[kind].append((time.perf_counter() - started) * 1000)

        view.plotter.renderer.GetActiveCamera().Azimuth(1)
        render("first")
        drawn = view.drawn
        for i in range(repeats):
            view.plotter.renderer.GetActiveCamera().Azimuth(2 if i % 2 else -2)
            render("camera")
            label = i % max(1, len(w.document.edited_names))
            w.editor.paint(PAINT, [(face, point)], label=label)
            render("dab")
        print(f"{path.name} ({w.document.mesh.n_faces:,} faces), edit mode, drawn {drawn!r}: first render "
              f"{timed['first'][0]:.0f} ms; after a camera turn median {statistics.median(timed['camera']):.0f} ms "
              f"(max {max(timed['camera']):.0f}); after a dab median {statistics.median(timed['dab']):.0f} ms "
              f"(max {max(timed['dab']):.0f}), {repeats} each", flush=True)
    viewport_module.PAINT_DIRECT_FACES = limit
    w.editor.stop()  # the edits go without the question about unsaved edits
    w.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", type=Path, action="append", help="mesh files (default: 50k and 2M faces)")
    p.add_argument("--memory", action="store_true", help="then run bench_viewer_memory.py (ten cycles)")
    p.add_argument("--loader-steps", type=Path, metavar="MESH", help="only time the loader's steps on MESH")
    p.add_argument("--trace", action="store_true", help="time the window's handlers inside the longest stalls")
    p.add_argument("--no-cuts", action="store_true", help="skip the superseded cuts and close during a cut")
    p.add_argument("--edit-renders", type=Path, metavar="MESH",
                   help="only time the GUI thread's renders in edit mode on MESH (full mesh here against the proxy)")
    p.add_argument("--cold-shaders", action="store_true",
                   help="Mesa's shader cache starts empty, as in a user's first session on a machine (default: a "
                        "new cache filled first by a separate process that opens and segments the first mesh, as "
                        "every later session finds it)")
    p.add_argument("--fill-shader-cache", action="store_true", help=argparse.SUPPRESS)  # that separate process
    args = p.parse_args(argv)
    if args.loader_steps:
        loader_steps(args.loader_steps)
        return 0
    if args.edit_renders:
        edit_renders(args.edit_renders)
        return 0
    meshes = args.mesh or [PSB / "Armadillo" / "284.off", big_mesh()]
    cache = tempfile.mkdtemp(prefix="sfcn_bench_stalls_cache_")
    os.environ["SFCN_CACHE_DIR"] = cache
    os.environ.setdefault("XDG_CACHE_HOME", cache)
    if not args.fill_shader_cache:
        # software OpenGL compiles each kind of draw's shaders once per machine (Mesa keeps them on disk): on
        # a cold cache the first big mesh's renders are two to three times dearer than ever after
        shaders = tempfile.mkdtemp(prefix="sfcn_bench_stalls_shaders_")
        os.environ["MESA_SHADER_CACHE_DIR"] = shaders
        if not args.cold_shaders:
            subprocess.run([sys.executable, str(Path(__file__).resolve()), "--fill-shader-cache", "--no-cuts",
                            "--mesh", str(meshes[0])], check=True, stdout=subprocess.DEVNULL)
        state = "empty at the start (--cold-shaders)" if args.cold_shaders else "filled by a separate process first"
        print(f"Mesa's shader cache: {state}", flush=True)

    from PySide6 import QtWidgets

    from app import compute

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    meter = StallMeter()
    trace = Trace() if args.trace else None
    watchdog = Watchdog(meter) if args.trace else None

    def measure(on: bool) -> None:
        if trace is not None:
            trace.on = on
            if on:
                trace.calls = []

    from bench.qt_wait import open_window, spin_until

    def spin(condition):
        spin_until(app, condition, timeout_s=1800.0)

    def settle(seconds):
        end = time.monotonic() + seconds
        spin(lambda: time.monotonic() > end)

    def new_window():
        _, w = open_window(cache, (1400, 880))
        spin(lambda: not w.busy() and w.chooser.current_models() is not None)  # model loaded, child warm
        w.open_mesh(WARM_UP_MESH)  # the window's first mesh compiles its shaders: not what a later open costs
        spin(lambda: not w.busy() and w.document.mesh is not None)
        settle(1.0)
        meter.watch(w.viewport.plotter.render_window)
        return w

    def idle(w):
        return not w.busy() and w.refine_settled()

    client = compute.shared_client()
    for path in meshes:
        window = new_window()
        meter.start()
        measure(True)
        started = time.perf_counter()
        shown = FirstShown(window.viewport, started)
        window.open_mesh(path)
        spin(lambda w=window: idle(w) and w.document.mesh is not None)
        loaded = time.perf_counter() - started
        spin(lambda w=window: shows_full(w.viewport))  # a big mesh: until the worker's picture shows
        settle(1.0)
        stalls = meter.stop()
        measure(False)
        mesh = window.document.mesh
        print(f"{path.name} ({mesh.n_faces:,} faces): loading {loaded:6.1f} s ({shown})   {stalls}", flush=True)
        if trace is not None:
            print(trace.report(meter), flush=True)
            print(watchdog.report(), flush=True)

        meter.start()
        measure(True)
        started = time.perf_counter()
        job = window.segment()
        spin(lambda w=window: idle(w))
        took = time.perf_counter() - started
        spin(lambda w=window: shows_full(w.viewport))
        settle(0.5)
        stalls = meter.stop()
        measure(False)
        if job.outcome != "succeeded":
            raise SystemExit(f"Segment {job.outcome}: {window.last_error}")
        stages = ", ".join(f"{k} {v:.1f}s" for k, v in window.stage_seconds.items())
        print(f"{path.name}: Segment {took:6.1f} s ({stages})   {stalls}", flush=True)
        if trace is not None:
            print(trace.report(meter), flush=True)
            print(watchdog.report(), flush=True)
        if args.no_cuts:
            window.close()
            window.deleteLater()
            settle(0.5)
            continue

        slider = window.model_panel.slider
        for value in SLOW_VALUES:
            slider.setValue(value)
            spin(lambda w=window: w.busy("refine"))
            cut = window.runner.get("refine")
            settle(0.3)
            if not cut.is_running():
                print(f"{path.name}: the cut at slider {value} ended within 0.3 s: nothing to supersede", flush=True)
                spin(lambda w=window: idle(w))
                continue
            n_cancelled = len(client.cancel_seconds)
            moved = time.perf_counter()
            slider.setValue(50)  # the default smoothness
            spin(lambda c=cut: not c.is_running())
            ended = time.perf_counter() - moved
            child = client.cancel_seconds[-1] if len(client.cancel_seconds) > n_cancelled else float("nan")
            smoothness = window.model_panel.default_smoothness * 10 ** ((value - 50) / 25)
            print(f"{path.name}: superseded cut at smoothness {smoothness:.3g}: {cut.outcome} "
                  f"{ended * 1000:6.0f} ms after the new value (the compute process answered "
                  f"{child * 1000:6.0f} ms after the cancel reached it)", flush=True)
            window.refine.cancel()  # the cut at the new value is not measured (on 2M faces it lasts minutes)
            spin(lambda w=window: idle(w))

        slider.setValue(100)  # the slowest cut
        spin(lambda w=window: w.busy("refine"))
        settle(0.3)
        started = time.perf_counter()
        window.close()
        print(f"{path.name}: close() during a cut at smoothness 300: {(time.perf_counter() - started) * 1000:.0f} ms",
              flush=True)
        window.deleteLater()
        settle(0.5)

    client.close()
    if args.memory:
        subprocess.run([sys.executable, str(ROOT / "bench" / "bench_viewer_memory.py"), "--cycles", "10"], check=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
