"""A monkey test of the real window under Xvfb (issue #22): random user actions for about 90 s with a fixed
seed, on the bundled samples with the bundled model, checking after each settled step that

- no error dialog opened and the window is alive;
- the view shows the document's current quantity;
- the segmentation shown belongs to the open mesh and its labels to the shown category (names, ids,
  legend);
- the refined labels shown are the cut at the slider's smoothness (the slider where the shown cut's
  smoothness puts it, and the labels the segmentation's own refiner gives at that smoothness), and there
  are none with the graph cut off.

Actions, some fired in quick succession before the window settles: Segment, choose a category, move the
smoothness slider, toggle the graph cut, show another quantity, load the ground truth, open another
sample, Cancel. Each action is done only when a user could do it (its control enabled)."""
from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from PySide6 import QtCore

from app import document as doc
from sfcn_core.labels import find_labels_beside, strip_category
from sfcn_core.resources import resource_path

pytestmark = pytest.mark.gui

SAMPLES = resource_path("samples")
MESHES = ["human_9", "octopus_125", "glasses_52", "plier_214", "airplane_74", "chair_114"]
SECONDS = 90
SEED = 22


def _slider_position(panel, smoothness: float) -> int:
    """Where `ModelPanel.set_smoothness` puts the slider for ``smoothness``."""
    v = 25.0 * math.log10(max(smoothness, 1e-12) / panel.default_smoothness) + panel.SLIDER_STEPS / 2
    return int(round(min(max(v, 0), panel.SLIDER_STEPS)))


def check_invariants(w, step: str) -> str:
    """Assert the invariants; returns what was shown: "refined", "predicted" (no cut) or "mesh"."""
    d = w.document
    assert w.isVisible(), step
    assert not w.error_boxes and not w.last_error, (step, w.last_error)
    shown = w.viewport.quantity
    current = d.quantities.get(d.current)
    assert (shown is None) == (current is None), (step, d.current)
    if current is not None:
        assert shown.name == current.name, step
        np.testing.assert_array_equal(shown.values, current.values, err_msg=step)
    if d.predicted is None:
        assert d.refined is None and doc.PREDICTED not in d.quantities, step
        return "mesh"
    mesh = d.mesh
    assert d.predicted.shape == (mesh.n_faces,), step
    assert d.label_names and all(n.startswith(f"{d.category}/") for n in d.label_names), (step, d.category)
    assert list(d.segmentation.label_names) == d.label_names, step
    n_labels = len(d.label_names)
    for name in (doc.PREDICTED, doc.REFINED):
        if name in d.quantities:
            values = d.quantities[name].values
            assert values.shape == (mesh.n_faces,) and 0 <= values.min() and values.max() < n_labels, (step, name)
    if d.current in (doc.PREDICTED, doc.REFINED):
        names = {strip_category(n) for n in d.label_names}
        assert set(w.viewport.legend_entries()) <= names, (step, w.viewport.legend_entries(), names)
    panel = w.model_panel
    if not panel.graphcut_check.isChecked():
        assert d.refined is None and doc.REFINED not in d.quantities, step
        return "predicted"
    if d.refined is None:
        return "predicted"
    assert panel.slider.value() == _slider_position(panel, d.smoothness), (step, panel.slider.value(), d.smoothness)
    expected = d.segmentation.refiner.refine(d.smoothness)
    np.testing.assert_array_equal(d.refined, expected, err_msg=f"{step}: not the cut at {d.smoothness}")
    assert w.cut_status.text() == "", step  # nothing stale once settled
    return "refined"


def test_monkey(qtbot, tmp_path):
    rng = random.Random(SEED)
    w = open_window(qtbot, settings_file(tmp_path))
    w.open_mesh(SAMPLES / "human_9.off")
    wait_idle(qtbot, w)
    qtbot.waitUntil(lambda: w.chooser.current_models() is not None, timeout=WAIT_MS)
    panel = w.model_panel
    categories = [panel.category_combo.itemData(i) for i in range(panel.category_combo.count())]
    assert None in categories and len(categories) > 5  # automatic and the bundled model's categories

    def segment():
        if panel.segment_button.isEnabled():
            w.segment()

    def category():
        if panel.category_combo.isEnabled():
            w.set_category(rng.choice(categories))

    def slider():
        if panel.slider.isEnabled():
            panel.slider.setValue(rng.randrange(0, panel.SLIDER_STEPS + 1))

    def graphcut():
        panel.graphcut_check.setChecked(not panel.graphcut_check.isChecked())

    def quantity():
        combo = w.display_panel.quantity_combo
        items = [i for i in range(combo.count()) if combo.itemText(i)]
        combo.setCurrentIndex(rng.choice(items))

    def ground_truth():
        mesh = w.document.mesh
        found = find_labels_beside(mesh.path) if mesh is not None else None
        if found is not None and w.truth_action.isEnabled():
            w.load_ground_truth(found)

    def open_other():
        w.open_mesh(SAMPLES / f"{rng.choice(MESHES)}.off")

    def cancel():
        if panel.cancel_button.isEnabled():
            qtbot.mouseClick(panel.cancel_button, QtCore.Qt.LeftButton)

    actions = [(segment, 5), (category, 2), (slider, 6), (graphcut, 2), (quantity, 3), (ground_truth, 1),
               (open_other, 1), (cancel, 2)]
    functions, weights = zip(*actions)
    counts: dict[str, int] = {}
    shown: dict[str, int] = {}
    end = time.monotonic() + SECONDS
    steps = 0
    while time.monotonic() < end:
        burst = rng.choices(functions, weights, k=rng.randint(1, 3))
        for action in burst:
            action()
            counts[action.__name__] = counts.get(action.__name__, 0) + 1
            qtbot.wait(rng.choice([0, 30, 150, 400]))  # some land during a cut or a Segment, some after
        wait_idle(qtbot, w)
        steps += 1
        seen = check_invariants(w, f"step {steps}: {[a.__name__ for a in burst]}")
        shown[seen] = shown.get(seen, 0) + 1
    assert steps > 10 and all(counts.get(f.__name__) for f in functions), counts  # every action was done
    assert shown.get("refined", 0) >= 5 and shown.get("predicted", 0) >= 1, shown  # both cases were checked
    assert w.document.mesh is not None

