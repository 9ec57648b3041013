"""One worker pattern for every long job: a function run on a QThread with progress, cancel and errors.

The function is called as ``fn(*args, progress=progress, cancel=cancel)`` on the worker thread;
``progress(stage, fraction)`` and ``cancel() -> bool`` are the callables `sfcn_core.pipeline.segment`
takes. Signals arrive on the GUI thread (queued), so slots may touch widgets. An exception never
escapes: `sfcn_core.errors.Cancelled` becomes `cancelled`, an `SFCNError` or OSError becomes `failed` with
its message as it is (what the window shows), and anything else `failed` with its type before the message
(a bug: the traceback goes to stderr).
"""
from __future__ import annotations

import gc
import sys
import threading
import time
import traceback

from PySide6 import QtCore

from sfcn_core.errors import Cancelled, SFCNError

GC_INTERVAL_MS = 250


class GuiThreadCollector:
    """Python's cyclic garbage collector run on the GUI thread only, while a window holds it.

    A collection runs on whichever thread happens to allocate. When it frees a Qt object on a worker
    thread, shiboken releases the GIL inside the C++ destructor and waits to take it back while holding
    Qt's object lock; a GUI thread that deletes a widget at that moment waits for the lock with the GIL
    held, and both wait for ever. So while any window is open (`acquire` .. `release`) automatic
    collection is off and a timer on the GUI thread collects the generations that are due, as the
    collector itself would; the last `release` puts it back as it was."""

    def __init__(self):
        self._holders = 0
        self._was_enabled = True
        self._timer: QtCore.QTimer | None = None

    def acquire(self) -> None:
        """Call on the GUI thread."""
        if self._holders == 0:
            self._was_enabled = gc.isenabled()
            gc.disable()
            self._timer = QtCore.QTimer()
            self._timer.setInterval(GC_INTERVAL_MS)
            self._timer.timeout.connect(collect_due_generations)
            self._timer.start()
        self._holders += 1

    def release(self) -> None:
        """Call on the GUI thread, once per `acquire`."""
        if self._holders == 0:
            return
        self._holders -= 1
        if self._holders == 0:
            self._timer.stop()
            self._timer = None
            if self._was_enabled:
                gc.enable()


def collect_due_generations() -> int | None:
    """Collect the oldest generation whose count passed its threshold (what automatic collection does);
    the generation collected, or None when none was due."""
    counts, thresholds = gc.get_count(), gc.get_threshold()
    for generation in (2, 1, 0):
        if thresholds[generation] and counts[generation] > thresholds[generation]:
            gc.collect(generation)
            return generation
    return None


gui_thread_collector = GuiThreadCollector()


class _Thread(QtCore.QThread):
    def __init__(self, job: Job):
        super().__init__()
        self._job = job

    def run(self) -> None:
        self._job._run()


class Job(QtCore.QObject):
    """A function run off the GUI thread.

    Signals: progress(stage, fraction), succeeded(result), failed(message), cancelled(), done() (after
    any of the three). ``seconds`` is the wall time of the run.
    """

    progress = QtCore.Signal(str, float)
    succeeded = QtCore.Signal(object)
    failed = QtCore.Signal(str)
    cancelled = QtCore.Signal()
    done = QtCore.Signal()
    _finished = QtCore.Signal(str, object)  # (outcome, payload) from the worker thread

    def __init__(self, name: str, fn, *args, parent=None, **kwargs):
        super().__init__(parent)
        self.name = name
        self._fn, self._args, self._kwargs = fn, args, kwargs
        self._cancel_event = threading.Event()
        self._thread: _Thread | None = None
        self.outcome: str | None = None  # "succeeded" | "failed" | "cancelled"
        self.result = None
        self.error: str | None = None
        self.seconds = 0.0
        self._finished.connect(self._deliver, QtCore.Qt.QueuedConnection)

    # -- GUI thread --------------------------------------------------------------------------
    def start(self) -> Job:
        if self._thread is not None:
            raise RuntimeError(f"job {self.name!r} was already started")
        self._thread = _Thread(self)
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._cancel_event.set()

    def is_running(self) -> bool:
        return self._thread is not None and self.outcome is None

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the thread ends (for shutdown); signals are delivered by the event loop later."""
        if self._thread is None:
            return True
        return self._thread.wait(-1 if timeout_s is None else int(timeout_s * 1000))

    def _deliver(self, outcome: str, payload) -> None:
        self.outcome = outcome
        if self._thread is not None:
            self._thread.wait()
        if outcome == "succeeded":
            self.result = payload
            self.succeeded.emit(payload)
        elif outcome == "cancelled":
            self.cancelled.emit()
        else:
            self.error = payload
            self.failed.emit(payload)
        self.done.emit()

    # -- worker thread -----------------------------------------------------------------------
    def is_cancelled(self) -> bool:
        return self._cancel_event.is_set()

    def _report(self, stage: str, fraction: float) -> None:
        self.progress.emit(str(stage), float(fraction))

    def _run(self) -> None:
        start = time.perf_counter()
        try:
            result = self._fn(*self._args, progress=self._report, cancel=self.is_cancelled, **self._kwargs)
        except BaseException as exc:  # noqa: BLE001 - every failure becomes a message, never a crash
            self.seconds = time.perf_counter() - start
            if isinstance(exc, Cancelled) or (self._cancel_event.is_set() and isinstance(exc, Exception)):
                self._finished.emit("cancelled", None)
            else:
                text = str(exc) or type(exc).__name__
                if not isinstance(exc, (SFCNError, OSError)):
                    traceback.print_exc(file=sys.stderr)  # a bug: keep the traceback for the report
                    text = f"{type(exc).__name__}: {text}"
                self._finished.emit("failed", text)
            return
        self.seconds = time.perf_counter() - start
        if self._cancel_event.is_set():
            self._finished.emit("cancelled", None)
        else:
            self._finished.emit("succeeded", result)
