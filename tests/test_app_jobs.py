"""`app.jobs.JobRunner` on real worker threads: one job per kind, outcomes handed over with the tag the job
was started with, cancel, and `changed` around each job."""
from __future__ import annotations

import threading

import pytest

from app.jobs import JobRunner
from sfcn_core.errors import SFCNError

pytestmark = pytest.mark.gui


def test_outcomes_carry_their_tag(qtbot):
    runner = JobRunner()
    seen, changes = [], []
    runner.changed.connect(lambda: changes.append(runner.busy()))
    gate = threading.Event()

    def work(x, progress, cancel):
        progress("working", 0.5)
        gate.wait(10)
        return 2 * x

    progress = []
    first = runner.start("a", work, 21, tag="mesh 1", on_success=lambda tag, r: seen.append((tag, r)),
                         on_progress=lambda stage, f: progress.append((stage, f)))
    assert runner.busy("a") and runner.busy() and not runner.busy("b")
    assert runner.start("a", work, 1, tag="mesh 2") is None  # one job per kind: a second click does nothing
    assert runner.get("a") is first
    gate.set()
    qtbot.waitUntil(lambda: not runner.busy(), timeout=10_000)
    assert seen == [("mesh 1", 42)] and progress == [("working", 0.5)]
    assert changes == [True, False]  # after the start, and after the result was handed over

    def fail(progress, cancel):
        raise SFCNError("bad.off: the file has no faces")

    failures = []
    runner.start("a", fail, tag="mesh 3", on_failure=lambda tag, message: failures.append((tag, message)))
    qtbot.waitUntil(lambda: not runner.busy(), timeout=10_000)
    assert failures and failures[0][0] == "mesh 3" and failures[0][1].endswith("bad.off: the file has no faces")

    def wait_for_cancel(progress, cancel):
        while not cancel():
            gate.wait(0.01)

    cancelled = []
    assert not runner.cancel("b")
    runner.start("b", wait_for_cancel, tag="mesh 4", on_cancel=cancelled.append,
                 on_success=lambda tag, r: seen.append(tag))
    assert runner.cancel("b")
    qtbot.waitUntil(lambda: not runner.busy(), timeout=10_000)
    assert cancelled == ["mesh 4"] and runner.get("b").outcome == "cancelled" and len(seen) == 1


class _Cycle:
    """An object in a reference cycle: only the cyclic collector frees it."""

    def __init__(self):
        self.me = self


def test_garbage_cycles_are_collected_on_the_gui_thread_while_a_window_holds_the_collector(qtbot):
    import gc
    import weakref

    from app.workers import GuiThreadCollector

    collector = GuiThreadCollector()
    assert gc.isenabled()
    collector.acquire()
    collector.acquire()  # a second window
    try:
        assert not gc.isenabled()
        freed_where: list[str] = []

        class Tracked(_Cycle):
            def __del__(self):
                freed_where.append(threading.current_thread().name)

        probe = Tracked()
        alive = weakref.ref(probe)
        del probe

        def make_garbage():  # a worker thread allocating: with automatic collection on, it would collect
            for _ in range(3 * gc.get_threshold()[0]):
                _Cycle()

        worker = threading.Thread(target=make_garbage, name="worker")
        worker.start()
        worker.join()
        assert alive() is not None  # nothing collected on the worker
        qtbot.waitUntil(lambda: alive() is None, timeout=10_000)  # the GUI thread's timer collected it
        assert freed_where == [threading.current_thread().name]
        collector.release()
        assert not gc.isenabled()  # the other window still holds it
    finally:
        collector.release()
    assert gc.isenabled()
    collector.release()  # a release too many changes nothing
    assert gc.isenabled()


def test_the_main_window_holds_the_collector_until_it_closes(qtbot, tmp_path):
    import gc

    from _gui import open_window, settings_file

    window = open_window(qtbot, settings_file(tmp_path))
    assert not gc.isenabled()
    window.close()
    assert gc.isenabled()
