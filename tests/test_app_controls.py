"""The viewer's controls in the real window under Xvfb: colours per quantity (colormap, percentile clamp,
centred diverging map, histogram), the picked-face panel, deselecting, isolating a label from the legend,
shading and view options, the screenshot options and the legend's size in device pixels."""
from __future__ import annotations

import numpy as np
import pytest
from _gui import open_window, settings_file, wait_idle
from PySide6 import QtCore

from app import document as doc
from sfcn_core.resources import resource_path

pytestmark = pytest.mark.gui

SAMPLES = resource_path("samples")
SIGNED = "x (signed)"


@pytest.fixture
def settings(tmp_path):
    return settings_file(tmp_path)


@pytest.fixture
def sample_window(qtbot, settings, sample_mesh_path):
    w = open_window(qtbot, settings)
    w.open_mesh(sample_mesh_path)
    wait_idle(qtbot, w)
    assert w.document.mesh is not None, w.last_error
    return w


def add_signed_quantity(w) -> np.ndarray:
    """A real signed field of the mesh: each face centroid's x about the mesh's middle."""
    centroids = w.document.mesh.face_centroids
    values = centroids[:, 0] - 0.5 * (centroids[:, 0].min() + centroids[:, 0].max())
    w.document.add_quantity(SIGNED, values, doc.SCALAR, group="features")
    return w.document.quantities[SIGNED].values


def lut_colour(viewport, value) -> np.ndarray:
    rgb = [0.0, 0.0, 0.0]
    viewport.actor.GetMapper().GetLookupTable().GetColor(float(value), rgb)
    return np.array(rgb)


def test_colours_per_quantity_percentile_clamp_colormap_and_histogram(qtbot, sample_window, settings):
    from matplotlib import colormaps

    w = sample_window
    values = add_signed_quantity(w)
    w.document.set_current(SIGNED)
    panel, mapper = w.colour_panel, w.viewport.actor.GetMapper()
    assert panel.isEnabled() and panel.name == SIGNED
    # a signed field starts on a diverging map centred at 0
    m = float(np.abs(values).max())
    np.testing.assert_allclose(mapper.GetScalarRange(), (-m, m), rtol=1e-6)
    assert panel.colouring.centred and panel.colouring.cmap == "coolwarm"
    np.testing.assert_allclose(lut_colour(w.viewport, 0.0), colormaps["coolwarm"](0.5)[:3], atol=0.02)
    # the histogram is the values' own
    counts, _ = np.histogram(values, bins=64)
    np.testing.assert_array_equal(panel.bars.getData()[1], counts)
    # percentile clamp, not centred: the range is numpy's percentiles
    panel.centred_check.setChecked(False)
    panel.mode_combo.setCurrentIndex(panel.mode_combo.findData("percentile"))
    panel.percentile_spin.setValue(5.0)
    expected = np.percentile(values, [5.0, 95.0])
    np.testing.assert_allclose(mapper.GetScalarRange(), expected, rtol=1e-6)
    np.testing.assert_allclose(panel.region.getRegion(), expected, rtol=1e-6)
    assert w.viewport._scalar_bar.GetVisibility()
    np.testing.assert_allclose(w.viewport._scalar_bar.GetLookupTable().GetRange(), expected, rtol=1e-6)
    # another colormap: the view's table is matplotlib's
    panel.cmap_combo.setCurrentIndex(panel.cmap_combo.findData("magma"))
    np.testing.assert_allclose(lut_colour(w.viewport, expected[0] - 1.0), colormaps["magma"](0.0)[:3], atol=0.01)
    np.testing.assert_allclose(lut_colour(w.viewport, expected[1] + 1.0), colormaps["magma"](1.0)[:3], atol=0.01)
    # dragging the histogram's region gives a manual range
    panel.region.setRegion((float(expected[0]) / 2, float(expected[1]) / 2))
    np.testing.assert_allclose(mapper.GetScalarRange(), expected / 2, rtol=1e-4)
    assert panel.colouring.mode == "manual"
    # kept per quantity name: another quantity has its own, this one comes back as it was
    w.document.set_current(doc.GROUND_TRUTH)
    assert not panel.isEnabled()
    w.document.set_current(SIGNED)
    np.testing.assert_allclose(mapper.GetScalarRange(), expected / 2, rtol=1e-4)
    # and in the settings: a new window on the same settings file colours it the same
    settings.sync()
    from app.colouring import ColouringStore

    stored = ColouringStore(QtCore.QSettings(settings.fileName(), QtCore.QSettings.IniFormat)).get(SIGNED, values)
    assert stored == panel.colouring


def test_unsigned_field_full_range_default(qtbot, sample_window):
    w = sample_window
    areas = w.document.mesh.face_areas
    w.document.add_quantity("area", areas, doc.SCALAR, group="features")
    w.document.set_current("area")
    assert w.colour_panel.colouring.cmap == "viridis" and not w.colour_panel.colouring.centred
    np.testing.assert_allclose(w.viewport.actor.GetMapper().GetScalarRange(),
                               (areas.min(), areas.max()), rtol=1e-5)


def click(qtbot, viewport, x, y) -> None:
    """A left click at display position (x, y) (VTK pixels, origin bottom left)."""
    interactor = viewport.plotter.interactor
    qtbot.mouseClick(interactor, QtCore.Qt.LeftButton, pos=QtCore.QPoint(x, interactor.height() - 1 - y))


def visible_face(viewport, mesh, seed=0) -> tuple[int, int, int]:
    """(face, x, y): a large face that an independent ray cast hits first at its centroid's pixel."""
    from test_app_window import _display_ray, first_hit

    width, height = viewport.plotter.interactor.width(), viewport.plotter.interactor.height()
    rng = np.random.default_rng(seed)
    for face in rng.choice(np.argsort(mesh.face_areas)[-500:], 80, replace=False):
        x, y = viewport.face_display_position(int(face))
        if 5 < x < width - 5 and 5 < y < height - 5 and viewport.legend_entry_at(x, y) < 0:
            origin, direction = _display_ray(viewport, x, y)
            if first_hit(mesh.triangles, origin, direction) == face:
                return int(face), x, y
    raise AssertionError("no visible face found to click")


def test_picked_face_panel_values_position_vertices_and_deselect(qtbot, sample_window):
    from sfcn_core.labels import read_labels

    w = sample_window
    values = add_signed_quantity(w)
    w.document.set_current(SIGNED)
    mesh = w.document.mesh
    face, x, y = visible_face(w.viewport, mesh)
    click(qtbot, w.viewport, x, y)
    qtbot.waitUntil(lambda: w.document.picked == face, timeout=5000)
    shown = w.pick_panel.values_table.values()
    assert shown[SIGNED] == f"{values[face]:.4g}"
    truth = read_labels(SAMPLES / "human_9_labels.txt", mesh)
    assert shown[doc.GROUND_TRUTH] == truth.names[truth.labels[face]]
    assert set(shown) == set(w.document.quantities)
    info = w.pick_panel.info.text()
    assert "vertices " + ", ".join(str(v) for v in mesh.faces[face]) in info
    assert all(f"{c:.4g}" in info for c in mesh.face_centroids[face])
    # a click on empty space (a corner of the view) deselects
    click(qtbot, w.viewport, 2, 2)
    qtbot.waitUntil(lambda: w.document.picked == -1, timeout=5000)
    assert w.pick_panel.values_table.rowCount() == 0 and w.viewport._highlight is None


def test_legend_click_isolates_a_label_and_again_shows_all(qtbot, sample_window):
    w = sample_window
    view = w.viewport
    assert w.document.current == doc.GROUND_TRUTH
    truth = w.document.quantities[doc.GROUND_TRUTH].values
    view.render()
    names = view.legend_entries()
    entry = 2
    x, y = view.legend_entry_position(entry)
    click(qtbot, view, x, y)
    label = int(np.unique(truth[truth >= 0])[entry])
    assert view.isolated == label
    assert w.document.picked == -1  # a legend click picks nothing
    np.testing.assert_array_equal(view.shown_alpha(), np.where(truth == label, 255, 0))
    assert view.actor.GetMapper().GetArrayName().endswith(f"only:{label}|{id(view)}")
    assert view.legend_entries() == names  # every label stays listed, to click back
    # a click on the surface where a hidden face is in front picks the isolated label's face behind it
    face, fx, fy = visible_face(view, w.document.mesh)
    if truth[face] != label:
        click(qtbot, view, fx, fy)
        qtbot.wait(50)
        assert w.document.picked == -1 or truth[w.document.picked] == label
    click(qtbot, view, x, y)
    assert view.isolated is None
    np.testing.assert_array_equal(view.shown_alpha(), np.full(truth.shape, 255))
    assert view.actor.GetMapper().GetArrayName() == f"q:{doc.GROUND_TRUTH}"


def camera_state(viewport):
    camera = viewport.plotter.renderer.GetActiveCamera()
    return (np.array(camera.GetPosition()), np.array(camera.GetFocalPoint()),
            np.array(camera.GetDirectionOfProjection()))


def test_shading_background_projection_presets_axes_kept_in_settings(qtbot, sample_window, settings):
    import scipy.sparse as sp

    w = sample_window
    view, options = w.viewport, w.view_options
    prop = view.actor.GetProperty()
    assert prop.GetInterpolation() == 0  # VTK_FLAT: the default
    options.smooth_action.trigger()
    assert prop.GetInterpolationAsString() == "Phong"
    # vertex normals: area-weighted sums of the adjacent triangles' normals, against a sparse incidence product
    mesh = w.document.mesh
    tri = mesh.triangles
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    incidence = sp.csr_matrix((np.ones(3 * mesh.n_faces), (mesh.faces.ravel(), np.repeat(np.arange(mesh.n_faces), 3))),
                              shape=(mesh.n_vertices, mesh.n_faces))
    expected = incidence @ cross
    expected /= np.maximum(np.linalg.norm(expected, axis=1, keepdims=True), 1e-300)
    used = np.linalg.norm(incidence @ cross, axis=1) > 0
    np.testing.assert_allclose(np.asarray(view.poly.point_data["Normals"])[used], expected[used], atol=1e-5)
    options.smooth_action.trigger()
    flat_image = view.screenshot()
    options.smooth_action.trigger()
    assert np.abs(view.screenshot().astype(int) - flat_image).sum() > 0  # smooth shading draws otherwise
    # a white background, in the picture's corners
    options.set_background("white")
    image = view.screenshot()
    assert (image[0, 0] == 255).all() and (image[-1, -1] == 255).all()
    # back faces in their own colour
    options.backface_action.trigger()
    np.testing.assert_allclose(view.actor.GetBackfaceProperty().GetColor(),
                               np.array([0xc8, 0x55, 0x3d]) / 255, atol=1e-3)
    # orthographic and preset views
    options.parallel_action.trigger()
    camera = view.plotter.renderer.GetActiveCamera()
    assert camera.GetParallelProjection()
    options.preset_actions["+x"].trigger()
    np.testing.assert_allclose(camera.GetDirectionOfProjection(), (-1, 0, 0), atol=1e-9)
    options.preset_actions["iso"].trigger()
    np.testing.assert_allclose(camera.GetDirectionOfProjection(), -np.ones(3) / np.sqrt(3), atol=1e-9)
    options.axes_action.trigger()
    assert view.plotter.renderer.axes_widget is not None and view.plotter.renderer.axes_widget.GetEnabled()
    # the side-by-side view gets the same options
    w.set_side_by_side(True)
    left = w.compare_viewport
    assert left.background() == "white" and left.smooth_shading() and left.orientation_axes()
    w.set_side_by_side(False)
    # they are preferences: a new window on the same settings starts with them
    settings.sync()
    again = open_window(qtbot, QtCore.QSettings(settings.fileName(), QtCore.QSettings.IniFormat))
    again.open_mesh(w.document.mesh.path)
    wait_idle(qtbot, again)
    assert again.viewport.background() == "white" and again.viewport.smooth_shading()
    assert again.viewport.plotter.renderer.GetActiveCamera().GetParallelProjection()
    assert again.viewport.actor.GetBackfaceProperty() is not None


def test_right_drag_pans_and_double_click_recentres(qtbot, sample_window):
    from PySide6.QtTest import QTest

    w = sample_window
    view = w.viewport
    interactor = view.plotter.interactor
    position, focal, direction = camera_state(view)
    centre = QtCore.QPoint(interactor.width() // 2, interactor.height() // 2)
    QTest.mousePress(interactor, QtCore.Qt.RightButton, QtCore.Qt.NoModifier, centre)
    for step in range(1, 6):
        QTest.mouseMove(interactor, centre + QtCore.QPoint(12 * step, 0))
    QTest.mouseRelease(interactor, QtCore.Qt.RightButton, QtCore.Qt.NoModifier, centre + QtCore.QPoint(60, 0))
    position2, focal2, direction2 = camera_state(view)
    np.testing.assert_allclose(direction2, direction, atol=1e-9)  # a pan: the camera only moved sideways
    assert np.linalg.norm(focal2 - focal) > 1e-3 * np.ptp(w.document.mesh.vertices)
    np.testing.assert_allclose(position2 - focal2, position - focal, atol=1e-9)
    # a double click on a face: the camera now turns about the surface point there
    face, x, y = visible_face(view, w.document.mesh)
    qtbot.mouseDClick(interactor, QtCore.Qt.LeftButton, pos=QtCore.QPoint(x, interactor.height() - 1 - y))
    position3, focal3, direction3 = camera_state(view)
    np.testing.assert_allclose(direction3, direction2, atol=1e-9)
    corners = w.document.mesh.triangles[face]
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    normal /= np.linalg.norm(normal)
    assert abs(np.dot(focal3 - corners[0], normal)) < 1e-6 * np.ptp(w.document.mesh.vertices)  # on its plane
    assert np.linalg.norm(focal3 - corners.mean(axis=0)) <= np.linalg.norm(corners - corners.mean(axis=0), axis=1).max()


def test_help_controls_lists_every_shortcut_and_mouse_control(qtbot, sample_window):
    from PySide6 import QtGui, QtWidgets

    from app.controls_help import MOUSE_CONTROLS

    w = sample_window
    dialog = w.show_controls()
    text = dialog.findChild(QtWidgets.QTextBrowser).toPlainText()
    shortcuts = [s.toString(QtGui.QKeySequence.NativeText) for a in w.actions() for s in a.shortcuts()
                 if not s.isEmpty()]
    assert len(shortcuts) >= 20
    for shortcut in shortcuts:
        assert shortcut in text
    for control, what in MOUSE_CONTROLS:
        assert control in text and what in text
    assert "Right-drag".lower() in text.lower() and "Double-click" in text
    dialog.close()
