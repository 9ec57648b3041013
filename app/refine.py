"""The refine controller: when the smoothness slider moves or the graph cut is switched on, re-runs only
the graph cut of the shown segmentation (its `Refiner`), debounced, one cut at a time, and puts the refined
labels in the document.

Every cut carries the segmentation it was made for and its smoothness; a cut whose segmentation is no
longer the document's (a Segment finished meanwhile, another mesh was opened) is dropped. While a Segment
runs no cut starts (the compute process does one request at a time, and the segmentation is about to be
replaced): a slider move then is honoured when the new segmentation arrives.

A cut that is superseded is cancelled in the compute process (the cut checks its cancel before every
move): a new slider value cancels the running cut and the latest value is cut next; a Segment cancels it
and starts at once; Cancel stops it and puts the slider back at the smoothness of the labels shown. While a
cut runs or waits, the progress bar says so (not "done") and `stale_note` says the shown labels are of
another smoothness."""
from __future__ import annotations

from PySide6 import QtCore

from . import document as doc
from . import tasks

DEBOUNCE_MS = 120


class RefineController(QtCore.QObject):
    """Follows the model panel's graph-cut check box and smoothness slider.

    ``refined(seconds)``: the document got new refined labels from a cut that took ``seconds``.
    ``error(title, message)``: a cut failed.
    """

    refined = QtCore.Signal(float)
    error = QtCore.Signal(str, str)
    stateChanged = QtCore.Signal()  # a cut started, ended or was asked for (`stale_note` may have changed)

    def __init__(self, document, panel, runner, parent=None):
        super().__init__(parent)
        self.document, self.panel, self.runner = document, panel, runner
        self.segmentation = None  # what the cuts are made of: the document's segmentation
        self.slider_moved = False  # until it is, Segment uses the model's own smoothness
        self._segment_slider: int | None = None  # the slider's position when the running Segment started
        self._pending = False
        self._show_next = False
        self._setting = False
        self._cutting: float | None = None  # the smoothness of the running cut
        self._restore_slider = False  # Cancel: the slider goes back to the shown cut's smoothness
        self.cancelled_cuts = 0  # cuts that ended cancelled (superseded or Cancel), for tests and the bench
        self._timer = QtCore.QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(DEBOUNCE_MS)
        self._timer.timeout.connect(self._run)
        panel.slider.valueChanged.connect(self._on_slider)
        panel.graphcut_check.toggled.connect(self._on_graphcut_toggled)

    def smoothness(self) -> float | None:
        """The smoothness for the next Segment: the slider's once it was moved, else None (the model's)."""
        return self.panel.smoothness() if self.slider_moved else None

    def segment_started(self) -> float | None:
        """A Segment starts: a cut running or waiting is cancelled (the Segment cuts at the slider's value
        itself, and the compute process is then free for it at once); remember the slider's position (a
        move during the run is kept when its result comes); returns `smoothness`."""
        superseded = self._timer.isActive() or self._pending
        self._timer.stop()
        superseded = self.runner.cancel("refine") or superseded
        self._pending = superseded  # should the Segment fail or be cancelled, the cut runs after all
        self._segment_slider = self.panel.slider.value()
        return self.smoothness()

    def cancel(self) -> bool:
        """Cancel: stop the running or waiting cut; the slider goes back to the smoothness of the refined
        labels shown. False when there was none."""
        waiting = self._timer.isActive() or self._pending
        self._timer.stop()
        self._pending = False
        running = self.runner.cancel("refine")
        if running:
            self._restore_slider = True
            self.panel.show_state("cancelling the graph cut…")
        elif waiting:
            self._show_shown_smoothness()
        self.stateChanged.emit()
        return running or waiting

    def _show_shown_smoothness(self) -> None:
        """The slider shows the smoothness of the refined labels shown (not a value no cut was made at)."""
        if self.document.refined is None or self.document.smoothness is None:
            return
        self._setting = True
        try:
            self.panel.set_smoothness(self.document.smoothness)
        finally:
            self._setting = False

    def stale_note(self) -> str:
        """'' when the refined labels shown are the slider's cut, else what is shown and what is coming."""
        if self.document.refined is None or self.document.smoothness is None:
            return ""
        if self._cutting is not None:
            return f"refined labels at smoothness {self.document.smoothness:.3g}; cutting at {self._cutting:.3g}…"
        if self._timer.isActive() or self._pending:
            return f"refined labels at smoothness {self.document.smoothness:.3g}; a cut is waiting"
        return ""

    def set_segmentation(self, result) -> None:
        """The document now shows ``result`` (a `Segmentation`): cut it from now on. The slider shows the
        smoothness it was cut with, unless the user moved the slider while it ran or the graph cut was
        switched on meanwhile: then it is cut again at the slider's value. The graph cut switched off
        meanwhile: its refined labels go."""
        self._release()
        self.segmentation = result
        self._pending = False  # a move during the run is seen below
        moved = self._segment_slider is not None and self._segment_slider != self.panel.slider.value()
        self._segment_slider = None
        if not self.panel.graphcut_check.isChecked():
            if result.refined is not None:
                self.document.set_refined(None)
            return
        if result.refined is None or moved:
            self._show_next = result.refined is None
            self._timer.start()
            return
        self._setting = True  # the slider moved to show the result, not by the user: no cut
        try:
            self.panel.set_smoothness(result.smoothness)
        finally:
            self._setting = False

    def segment_ended(self) -> None:
        """The Segment failed or was cancelled: a cut asked for meanwhile runs on the shown segmentation."""
        self._segment_slider = None
        if self._pending:
            self._run()

    def reset(self) -> None:
        """A new mesh: nothing to cut until it is segmented (a cut still running is cancelled)."""
        self._release()
        self.segmentation = None
        self._segment_slider = None
        self._pending = False
        self._timer.stop()
        self.runner.cancel("refine")
        self.stateChanged.emit()

    def _release(self) -> None:
        """The shown segmentation is replaced: its refiner may let go of what it holds (the compute
        process's copy of the segmentation)."""
        release = getattr(getattr(self.segmentation, "refiner", None), "release", None)
        if release is not None:
            release()

    def settled(self) -> bool:
        """No graph cut waiting or running (for tests and scripts)."""
        return not self._timer.isActive() and not self.runner.busy("refine") and not self._pending

    def _on_graphcut_toggled(self, on: bool) -> None:
        self.panel.slider.setEnabled(on)
        if self.document.predicted is None:
            return
        if on:
            self._show_next = self.document.current == doc.PREDICTED
            self._timer.start()
        else:
            self._timer.stop()
            self._pending = False
            self.runner.cancel("refine")
            self.document.set_refined(None)
            if not self.document.current:
                self.document.set_current(doc.PREDICTED)

    def _on_slider(self, _value) -> None:
        if self._setting:
            return
        self.slider_moved = True
        if self._cutting is not None and self._cutting != self.panel.smoothness():
            self.runner.cancel("refine")  # superseded: the compute process stops it at its next move
        self._restore_slider = False
        self._timer.start()
        self.stateChanged.emit()

    def _run(self) -> None:
        if self.segmentation is None or not self.panel.graphcut_check.isChecked():
            self._pending = False
            return
        if self.runner.busy("refine") or self.runner.busy("segment"):
            self._pending = True  # run when the cut (`_after`) or the Segment (`set_segmentation`) ends
            return
        self._pending = False
        seg = self.segmentation
        smoothness = self.panel.smoothness()
        job = self.runner.start("refine", tasks.refine, seg.refiner, smoothness, tag=seg,
                                on_success=self._on_refined, on_cancel=self._on_cancelled,
                                on_failure=self._on_failed)
        if job is not None:
            self._cutting = smoothness
            self._restore_slider = False
            self.panel.show_state(f"graph cut at smoothness {smoothness:.3g}…", 0)
            job.done.connect(self._after)
            self.stateChanged.emit()

    def _on_refined(self, seg, result) -> None:
        labels, smoothness, seconds = result
        if seg is not self.segmentation or seg is not self.document.segmentation:
            return  # a cut of a previous segmentation, or of the previous mesh's
        if not self.panel.graphcut_check.isChecked():
            return
        if not self.runner.busy("segment"):
            self.panel.show_state("done", 1000)
        self.document.set_refined(labels, smoothness)
        if self._show_next or not self.document.current:
            self._show_next = False
            self.document.set_current(doc.REFINED)
        self.refined.emit(seconds)

    def _on_cancelled(self, seg) -> None:
        self.cancelled_cuts += 1
        if self._restore_slider and seg is self.segmentation and not self.runner.busy("segment"):
            self._show_shown_smoothness()
            self.panel.show_state("graph cut cancelled")

    def _on_failed(self, _seg, message) -> None:
        if not self.runner.busy("segment"):
            self.panel.show_state("graph cut failed")
        self.error.emit("Refine failed", message)

    def _after(self) -> None:
        self._cutting = None
        self._restore_slider = False
        if self._pending:
            self._run()
        self.stateChanged.emit()
