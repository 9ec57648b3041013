"""The viewer's controls in the real window under Xvfb: colours per quantity (colormap, percentile clamp,
centred diverging map, histogram), the picked-face panel, deselecting, isolating a label from the legend,
shading and view options, the screenshot options and the legend's size in device pixels."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _gui import open_and_wait, open_window, settings_file, wait_idle
from _raycast import camera_ray, exact_first_hit
from PySide6 import QtCore, QtWidgets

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
    return open_and_wait(qtbot, open_window(qtbot, settings), sample_mesh_path)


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
    width, height = viewport.plotter.interactor.width(), viewport.plotter.interactor.height()
    rng = np.random.default_rng(seed)
    for face in rng.choice(np.argsort(mesh.face_areas)[-500:], 80, replace=False):
        x, y = viewport.face_display_position(int(face))
        if 5 < x < width - 5 and 5 < y < height - 5 and viewport.legend_entry_at(x, y) < 0:
            origin, direction = camera_ray(viewport.plotter.renderer, x, y)
            if exact_first_hit(mesh.triangles, origin, direction) == face:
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
    from app.viewport import LEGEND_HIDDEN_COLOUR

    greyed = [np.allclose(view._legend_box.GetEntryColor(i), LEGEND_HIDDEN_COLOUR) for i in range(len(names))]
    assert greyed == [i != entry for i in range(len(names))]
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
    camera = view.plotter.renderer.GetActiveCamera()
    half_height = camera.GetDistance() * np.tan(np.radians(camera.GetViewAngle()) / 2)
    options.parallel_action.trigger()
    assert camera.GetParallelProjection()
    assert camera.GetParallelScale() == pytest.approx(half_height)  # the mesh keeps its size on screen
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


def test_lighting_none_shows_each_face_in_its_exact_colour_and_is_kept(qtbot, sample_window, settings):
    """View > Lighting: the light kit shades a face's colour; None (flat colours) draws it exactly as the
    legend does; Headlight is one light at the camera. Kept in the settings, and the left view gets it."""
    w = sample_window
    view, options = w.viewport, w.view_options
    w.document.set_current(doc.GROUND_TRUTH)
    assert view.lighting() == "kit" and options.lighting_actions["kit"].isChecked()
    face, x, y = visible_face(view, w.document.mesh)
    colour = np.asarray(view.poly.cell_data[view.actor.GetMapper().GetArrayName()])[face][:3].astype(int)

    def pixel():
        image = view.screenshot()
        return image[image.shape[0] - 1 - y, x][:3].astype(int)

    shaded = pixel()
    assert np.abs(shaded - colour).max() > 8  # the light kit darkens or brightens it
    options.lighting_actions["none"].trigger()
    assert not view.actor.GetProperty().GetLighting()
    assert np.abs(pixel() - colour).max() <= 2
    options.lighting_actions["headlight"].trigger()
    lights = list(view.plotter.renderer.GetLights())
    assert len(lights) == 1 and lights[0].LightTypeIsHeadlight() and view.actor.GetProperty().GetLighting()
    w.set_side_by_side(True)
    assert w.compare_viewport.lighting() == "headlight"
    w.set_side_by_side(False)
    settings.sync()
    again = open_window(qtbot, QtCore.QSettings(settings.fileName(), QtCore.QSettings.IniFormat))
    assert again.viewport.lighting() == "headlight" and again.view_options.lighting_actions["headlight"].isChecked()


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


def test_screenshot_multiplier_transparent_background_legend_and_clipboard(qtbot, sample_window, tmp_path):
    from PIL import Image
    from PySide6 import QtGui

    w = sample_window
    dialog = w.capture_dialog()
    width, height = w.viewport.plotter.renderer.GetSize()
    dialog.scale_spin.setValue(2)
    dialog.background_combo.setCurrentIndex(dialog.background_combo.findData("transparent"))
    dialog.legend_check.setChecked(True)
    written = dialog.save(tmp_path / "shot")
    assert written == tmp_path / "shot.png"
    with Image.open(written) as image:  # an independent reader
        assert image.mode == "RGBA"
        pixels = np.asarray(image)
    assert pixels.shape == (2 * height, 2 * width, 4)
    assert (pixels[[0, 0, -1, -1], [0, -1, 0, -1], 3] == 0).all()  # nothing drawn in the corners
    assert (pixels[..., 3] == 255).mean() > 0.02  # the mesh, opaque
    x0, y0, x1, y1 = (2 * v for v in w.viewport.legend_rect())
    legend = pixels[2 * height - int(y1):2 * height - int(y0), int(x0):int(x1), 3]
    assert (legend > 0).mean() > 0.9  # the legend's box is drawn over the transparent background
    # without the legend: that corner is empty, and the view shows its legend again afterwards
    dialog.legend_check.setChecked(False)
    dialog.scale_spin.setValue(1)
    plain = dialog.image()
    assert plain.shape == (height, width, 4)
    assert (plain[height - int(y1 / 2):height - int(y0 / 2), int(x0 / 2):int(x1 / 2), 3] == 0).mean() > 0.9
    assert w.viewport.legend_rect() is not None and w.viewport.background() == "dark"
    # white background, copied to the clipboard
    dialog.background_combo.setCurrentIndex(dialog.background_combo.findData("white"))
    copied = dialog.copy()
    clip = QtGui.QGuiApplication.clipboard().image()
    assert (clip.width(), clip.height()) == (width, height) == (copied.shape[1], copied.shape[0])
    assert QtGui.QColor(clip.pixel(0, 0)).name() == "#ffffff"
    # a folder that does not exist: one error naming the file, no crash
    assert dialog.save(tmp_path / "missing" / "shot.png") is None
    assert "missing" in w.last_error
    w.error_box.close()


def projected_vertices(viewport, vertices) -> np.ndarray:
    """(V, 2) display positions of ``vertices`` through VTK's own coordinate transform (one call each)."""
    from vtkmodules.vtkRenderingCore import vtkCoordinate

    coordinate = vtkCoordinate()
    coordinate.SetCoordinateSystemToWorld()
    renderer = viewport.plotter.renderer
    out = np.empty((len(vertices), 2))
    for i, v in enumerate(vertices):
        coordinate.SetValue(*v)
        out[i] = coordinate.GetComputedDoubleDisplayValue(renderer)
    return out


@pytest.mark.parametrize("size", [(640, 480), (560, 420)])
def test_legend_leaves_the_mesh_free_in_a_small_window(qtbot, sample_window, size):
    """Bug 8: in a small window the legend shrinks and moves so that it covers none of the mesh where a
    corner has room (640 x 480), and far less of it than the old top-left placement at full size where none
    has (560 x 420: the view is 164 pixels wide)."""
    from app.viewport import LEGEND_ENTRY_PX, LEGEND_MARGIN_PX

    w = sample_window
    w.resize(*size)
    qtbot.wait(50)
    view = w.viewport
    view.render()
    width, height = view.plotter.renderer.GetSize()
    points = projected_vertices(view, w.document.mesh.vertices)

    def inside(rect):
        x0, y0, x1, y1 = rect
        return int(np.count_nonzero((points[:, 0] >= x0) & (points[:, 0] <= x1)
                                    & (points[:, 1] >= y0) & (points[:, 1] <= y1)))

    n, chars = 8, len("lowerleg")
    old_h, old_w = min(LEGEND_ENTRY_PX * n, 0.6 * height), min(LEGEND_ENTRY_PX * (1.5 + 0.55 * chars), 0.45 * width)
    old = (LEGEND_MARGIN_PX, height - LEGEND_MARGIN_PX - old_h, LEGEND_MARGIN_PX + old_w, height - LEGEND_MARGIN_PX)
    assert inside(old) > 150  # the old placement covered the mesh here
    if size == (640, 480):
        assert inside(view.legend_rect()) == 0
    else:
        assert inside(view.legend_rect()) < inside(old) / 5


LEGEND_AT_200 = r"""
import sys, time
from PySide6 import QtCore, QtWidgets
from app.window import MainWindow

def main():
    app = QtWidgets.QApplication(sys.argv[:1])
    w = MainWindow(settings=QtCore.QSettings(sys.argv[2], QtCore.QSettings.IniFormat))
    w.resize(790, 580)
    w.show()
    w.open_mesh(sys.argv[1])
    end = time.monotonic() + 120
    while (w.busy() or w.document.mesh is None) and time.monotonic() < end:
        app.processEvents()
        time.sleep(0.01)
    for _ in range(20):
        app.processEvents()
    view = w.viewport
    view.render()
    x0, y0, x1, y1 = view.legend_rect()
    w.document.set_picked(0)
    view.render()
    print("ratio", view.devicePixelRatioF(), "view", *view.plotter.renderer.GetSize(), "logical",
          view.plotter.interactor.width(), view.plotter.interactor.height(), "entry", (y1 - y0) / 8,
          "marker", view._marker.GetProperty().GetPointSize(), "bar", view._scalar_bar.GetMaximumWidthInPixels())
    w.close()

if __name__ == "__main__":
    main()
"""


def test_legend_and_pick_marker_sized_in_device_pixels(tmp_path, sample_mesh_path):
    """Bug 8: at 200% scaling (QT_SCALE_FACTOR=2, a new process) the legend's entries and the pick marker
    are twice as many device pixels as at 100%, the same size to the eye."""
    import os
    import subprocess
    import sys

    from app.viewport import LEGEND_ENTRY_PX, MARKER_POINT_PX, SCALAR_BAR_WIDTH_PX

    scale = "2"
    script = tmp_path / "legend_at_scale.py"
    script.write_text(LEGEND_AT_200)
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, QT_SCALE_FACTOR=scale, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, str(script), str(sample_mesh_path), str(tmp_path / "s.ini")], env=env,
                         capture_output=True, text=True, timeout=300, cwd=root)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("ratio")), None)
    assert line is not None, out.stderr[-2000:]
    words = line.split()
    figures = {words[i]: words[i + 1:i + 3] for i in range(0, len(words), 1) if words[i].isalpha()}
    ratio = float(figures["ratio"][0])
    assert ratio == float(scale)
    view_px, logical = [int(v) for v in figures["view"]], [int(v) for v in figures["logical"]]
    assert view_px[1] == pytest.approx(ratio * logical[1], abs=2)  # the renderer draws in device pixels
    assert float(figures["entry"][0]) == pytest.approx(LEGEND_ENTRY_PX * ratio, abs=1)
    assert float(figures["marker"][0]) == pytest.approx(MARKER_POINT_PX * ratio)
    assert int(figures["bar"][0]) == round(SCALAR_BAR_WIDTH_PX * ratio)


def test_docks_toolbar_geometry_and_folders_saved_between_runs(qtbot, settings, sample_mesh_path):
    from app.layout import last_folder

    w = open_window(qtbot, settings)
    assert set(w.docks) == {"model", "display", "colours", "pick", "truth", "edit"}
    assert all(w.dockWidgetArea(d) == QtCore.Qt.RightDockWidgetArea for d in w.docks.values())
    assert w.toolbar.isVisible() and w.segment_action in w.toolbar.actions()
    w.open_mesh(sample_mesh_path)
    wait_idle(qtbot, w)
    # the user moves the Colours panel to the left, floats the ground truth, closes the picked face
    w.addDockWidget(QtCore.Qt.LeftDockWidgetArea, w.docks["colours"])
    w.docks["truth"].setFloating(True)
    w.docks["pick"].close()
    qtbot.wait(50)  # the docks' new places are laid out before the user sizes the window
    w.resize(700, 520)
    qtbot.wait(50)
    size = (w.width(), w.height())  # at least the width the two dock areas need
    w.close()
    settings.sync()
    again = open_window(qtbot, QtCore.QSettings(settings.fileName(), QtCore.QSettings.IniFormat))
    assert again.dockWidgetArea(again.docks["colours"]) == QtCore.Qt.LeftDockWidgetArea
    assert again.docks["truth"].isFloating()
    assert not again.docks["pick"].isVisible() and again.docks["model"].isVisible()
    assert last_folder(again.settings, "mesh") == str(sample_mesh_path.resolve().parent)
    # open_window sizes the window itself: the geometry saved is the one the first window closed with
    restored = QtWidgets.QMainWindow()
    assert restored.restoreGeometry(again.settings.value("window/geometry"))
    assert (restored.width(), restored.height()) == size and size[1] == 520


def in_front(dock) -> bool:
    """Whether ``dock`` is the tab shown of those that share its place (a dock behind shows no pixel)."""
    QtWidgets.QApplication.processEvents()
    return not dock.visibleRegion().isEmpty()


def test_colours_and_picked_face_share_a_place_and_the_one_in_use_comes_forward(qtbot, settings, sample_mesh_path):
    """By default the Colours and Picked face panels are two tabs of one place, so neither is squeezed in a
    window of ordinary height, and the Segment and Display panels keep the height they ask for (the others
    share the rest; on pytest-xvfb's 600-pixel screen there is none to share). Showing a
    scalar quantity brings Colours forward, picking a face brings Picked face forward; a panel the user
    closed stays closed."""
    w = open_and_wait(qtbot, open_window(qtbot, settings), sample_mesh_path)  # 790 x 580: pytest-xvfb's screen
    colours, pick = w.docks["colours"], w.docks["pick"]
    assert w.tabifiedDockWidgets(colours) == [pick] and in_front(pick) and not in_front(colours)
    for name in ("model", "display"):
        scroll = w.docks[name].widget()
        assert scroll.height() >= scroll.widget().sizeHint().height(), name  # not scrolled
    add_signed_quantity(w)
    w.document.set_current(SIGNED)
    assert in_front(colours) and not in_front(pick)
    face, x, y = visible_face(w.viewport, w.document.mesh)
    click(qtbot, w.viewport, x, y)
    qtbot.waitUntil(lambda: w.document.picked == face, timeout=5000)
    assert in_front(pick) and not in_front(colours)
    w.document.set_current(doc.GROUND_TRUTH)  # labels: Colours has nothing to offer, the pick stays
    assert in_front(pick)
    pick.close()
    click(qtbot, w.viewport, x, y)
    w.document.set_current(SIGNED)
    w.document.set_picked(face)
    assert not pick.isVisible() and in_front(colours)


def test_side_by_side_with_any_quantity(qtbot, sample_window):
    w = sample_window
    values = add_signed_quantity(w)
    w.set_side_by_side(True)
    left, panel = w.compare_viewport, w.display_panel
    assert left.quantity is w.document.quantities[doc.GROUND_TRUTH]  # the default
    panel.compare_combo.setCurrentIndex(panel.compare_combo.findData(SIGNED))
    assert left.quantity.name == SIGNED and left._title.text() == SIGNED
    m = float(np.abs(values).max())
    np.testing.assert_allclose(left.actor.GetMapper().GetScalarRange(), (-m, m), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(left.poly.cell_data[f"q:{SIGNED}"]), values)
    # its colours follow the Colours panel when the main view shows the same quantity
    w.document.set_current(SIGNED)
    w.colour_panel.centred_check.setChecked(False)
    np.testing.assert_allclose(left.actor.GetMapper().GetScalarRange(), (values.min(), values.max()), rtol=1e-5)
    # the choice is kept while the quantities change
    w.document.add_quantity("area", w.document.mesh.face_areas, doc.SCALAR, group="features")
    assert left.quantity.name == SIGNED and panel.compare_combo.currentData() == SIGNED
    w.set_side_by_side(False)


def test_labels_kept_for_comparison_stay_through_another_segment_and_show_on_the_left(qtbot, sample_window,
                                                                                       settings, tmp_path):
    """Segment > Keep labels for comparison (Ctrl+K): the shown labels become a quantity of their own that a
    later Segment (another category here; another model alike) leaves as it was, chosen for the left view,
    so two segmentations are compared side by side as a segmentation and the ground truth are."""
    from _gui import segment_and_wait

    assert not open_window(qtbot, settings).keep_action.isEnabled()  # no mesh, no labels to keep
    w = sample_window
    segment_and_wait(qtbot, w)
    assert w.document.category == "Human" and w.keep_action.isEnabled()
    human = w.document.refined.copy()
    w.document.set_current(doc.REFINED)
    name = w.keep_labels()
    model = Path(w.document.segmentation.model_path).stem
    assert name == f"kept: {doc.REFINED}, {model}, Human" and w.display_panel.compare_name == name
    kept = w.document.quantities[name]
    assert kept.kind == doc.CATEGORICAL and kept.label_names == w.document.quantities[doc.REFINED].label_names
    np.testing.assert_array_equal(kept.values, human)
    second = w.keep_labels()
    assert second == f"{name} (2)" and name in w.document.quantities  # a second keep replaces nothing
    w.set_category("Ant")
    segment_and_wait(qtbot, w)
    assert w.document.category == "Ant" and not np.array_equal(w.document.refined, human)
    np.testing.assert_array_equal(w.document.quantities[name].values, human)  # left as it was
    assert w.display_panel.compare_combo.findData(name) >= 0 and w.display_panel.quantity_combo.findData(name) >= 0
    w.set_side_by_side(True)
    qtbot.waitUntil(lambda: w.compare_viewport.quantity is not None, timeout=5000)
    assert w.compare_viewport.quantity.name == second and w.viewport.quantity.name == w.document.current
    # the left view's title says how much of the surface the two give the same label name
    shown = w.document.quantities[w.document.current]
    left_names = np.array([n.split("/")[-1] for n in kept.label_names])[kept.values]
    right_names = np.array([n.split("/")[-1] for n in shown.label_names])[shown.values]
    areas = w.document.mesh.face_areas
    expected = areas[left_names == right_names].sum() / areas.sum()
    assert w.compare_viewport._title.text() == f"{second}: agrees on {expected:.1%} of the area"
    w.document.set_current(name)  # the same labels on both sides
    assert w.document.agreement(name, second) == 1.0
    # shown, kept labels are what an export writes, with the names of the category they were made for
    from app.export import export_labels
    from sfcn_core.labels import read_labels

    written = read_labels(export_labels(w.document, "ply", tmp_path / "kept"), w.document.mesh)
    np.testing.assert_array_equal(np.array(written.names)[written.labels], left_names)
    assert w.document.keep_labels() == f"{name} (3)"  # keeping kept labels again: a copy of them
