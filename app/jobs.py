"""The window's job runner: starts each long job on a worker (`app.workers.Job`), at most one per kind,
tracks and cancels them, and hands every outcome to its callbacks with the tag the job was started with
(the mesh, model path or refiner it worked on), so a late result can be told from a current one."""
from __future__ import annotations

from PySide6 import QtCore

from .workers import Job


class JobRunner(QtCore.QObject):
    """One running job per kind ("load", "model", "segment", "refine", ...).

    ``jobs``: kind -> the latest `Job` of that kind (running or finished; a finished one is deleted when
    the next of its kind starts, so a session does not keep every result it ever had). ``changed`` is
    emitted when a job starts and after each job's callbacks ran, so the window can update what is enabled.
    """

    changed = QtCore.Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.jobs: dict[str, Job] = {}

    def start(self, kind: str, fn, *args, tag=None, on_success=None, on_failure=None, on_cancel=None,
              on_progress=None) -> Job | None:
        """Run ``fn(*args, progress=, cancel=)`` off the GUI thread, unless a job of ``kind`` is running
        (then None: a second click does nothing). ``on_success(tag, result)``, ``on_failure(tag, message)``
        and ``on_cancel(tag)`` run on the GUI thread; ``on_progress(stage, fraction)`` too. A failure with
        no ``on_failure`` is not shown (the job that needs the result reports it)."""
        if self.busy(kind):
            return None
        job = Job(kind, fn, *args, parent=self)
        if on_success is not None:
            job.succeeded.connect(lambda result: on_success(tag, result))
        if on_failure is not None:
            job.failed.connect(lambda message: on_failure(tag, message))
        if on_cancel is not None:
            job.cancelled.connect(lambda: on_cancel(tag))
        if on_progress is not None:
            job.progress.connect(on_progress)
        job.done.connect(self.changed.emit)
        previous = self.jobs.get(kind)
        if previous is not None:  # finished (busy is checked above): it goes, with its result and tag
            previous.deleteLater()
        self.jobs[kind] = job
        job.start()
        self.changed.emit()
        return job

    def get(self, kind: str) -> Job | None:
        return self.jobs.get(kind)

    def busy(self, kind: str | None = None) -> bool:
        """A job of ``kind`` (of any kind when None) is running."""
        kinds = [kind] if kind else list(self.jobs)
        return any(self.jobs[k].is_running() for k in kinds if k in self.jobs)

    def cancel(self, kind: str) -> bool:
        """Ask the running job of ``kind`` to stop; False when none runs."""
        job = self.jobs.get(kind)
        if job is None or not job.is_running():
            return False
        job.cancel()
        return True

    def cancel_all(self) -> None:
        """Ask every running job to stop (returns at once)."""
        for job in self.jobs.values():
            job.cancel()

    def wait(self, kinds, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` in all for the jobs of ``kinds`` to end; True when none runs."""
        import time

        end = time.monotonic() + timeout_s
        for kind in kinds:
            job = self.jobs.get(kind)
            if job is not None and not job.wait(max(0.0, end - time.monotonic())):
                return False
        return True

    def stop_all(self, timeout_s: float = 30) -> None:
        """Cancel every job and wait for their threads (the window is closing)."""
        for job in self.jobs.values():
            job.cancel()
        for job in self.jobs.values():
            job.wait(timeout_s)
