"""Issue #22, big meshes: a mesh above `proxy.PROXY_MIN_FACES` is shown as its proxy while it loads, the
full mesh drawn off the GUI thread replaces it (the picture is the same as the full mesh drawn here), the
proxy stands in again while the camera moves, and the labels, legend and picking are the full mesh's.
Real window under Xvfb, a real 50,984-face PSB mesh with its ground truth."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _gui import WAIT_MS, open_window, settings_file, wait_idle
from PySide6 import QtCore, QtWidgets
from test_app_controls import click, visible_face

from app import document as doc
from app import viewport as viewport_module
from app.capture import CaptureOptions, capture
from app.proxy import PROXY_MIN_FACES, cluster, make_proxy, proxy_divisions
from app.viewport import label_rgb, present_labels, quantity_colours
from sfcn_core.read_mesh import load_mesh


@pytest.fixture(scope="module")
def armadillo(psb_root):
    return psb_root / "Armadillo" / "284.off"


def test_the_proxy_is_a_clustering_of_the_mesh_and_names_its_faces(armadillo):
    mesh = load_mesh(armadillo)
    divisions = proxy_divisions(mesh.n_faces)
    points, triangles, source = cluster(mesh.vertices, mesh.faces, divisions)
    assert 1000 < len(triangles) < mesh.n_faces / 3
    assert np.all(np.diff(source) > 0) and source.min() >= 0 and source.max() < mesh.n_faces
    assert np.all((triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                  & (triangles[:, 0] != triangles[:, 2]))
    # each proxy corner is the mean of its grid cell's vertices: within one cell of the source face's corner
    cell = float((mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)).max()) / divisions
    corner_gap = np.linalg.norm(points[triangles] - mesh.vertices[mesh.faces[source]], axis=2)
    assert corner_gap.max() <= cell * np.sqrt(3) * 1.001
    # the same surface, coarser: about the same area
    proxy = make_proxy(mesh.vertices, mesh.faces)
    assert proxy.n_faces == len(triangles)
    assert abs(proxy.poly.area / mesh.face_areas.sum() - 1) < 0.15
    with pytest.raises(IndexError):  # a mapping into the proxy's own faces would fit; the full mesh's ids do not
        np.asarray(proxy.poly.regular_faces)[source.max()]


def _record(viewport):
    drawn = []
    viewport.plotter.render_window.AddObserver("EndEvent", lambda *_: drawn.append(viewport.drawn))
    return drawn


def _picture_is_the_full_mesh(qtbot, viewport):
    """Wait for the worker's picture; it is what the GUI thread draws of the full mesh, to the pixel."""
    qtbot.waitUntil(lambda: viewport.drawn == "picture", timeout=WAIT_MS)
    picture = np.asarray(viewport.plotter.screenshot(return_img=True)).astype(int)
    assert viewport.drawn == "picture"
    full = viewport.screenshot().astype(int)  # the GUI thread draws the full mesh itself
    assert picture.shape == full.shape
    assert np.abs(picture - full).mean() < 0.5, "the worker's picture differs from the full mesh drawn here"
    assert (np.abs(picture - full).max(axis=2) > 40).mean() < 0.002
    return picture


def test_a_big_mesh_shows_its_proxy_then_the_full_mesh(qtbot, tmp_path, armadillo):
    mesh = load_mesh(armadillo)
    assert mesh.n_faces > PROXY_MIN_FACES
    w = open_window(qtbot, settings_file(tmp_path))
    view = w.viewport
    drawn = _record(view)
    order = []
    view.previewReady.connect(lambda proxy: order.append(("preview", proxy.n_faces)))
    w.meshLoaded.connect(lambda _path: order.append(("loaded", w.document.mesh.n_faces)))
    w.open_mesh(armadillo)
    wait_idle(qtbot, w)
    assert [kind for kind, _ in order] == ["preview", "loaded"]  # the preview came before the mesh
    assert order[0][1] == view.proxy.n_faces < mesh.n_faces and order[1][1] == mesh.n_faces
    qtbot.waitUntil(lambda: view.drawn == "picture", timeout=WAIT_MS)
    # preview, then the proxy with the ground truth's colours, then the full mesh's picture; the GUI thread
    # never drew the full mesh itself
    assert "preview" in drawn and "proxy" in drawn and "mesh" not in drawn
    assert drawn.index("preview") < drawn.index("proxy") < drawn.index("picture")
    picture = _picture_is_the_full_mesh(qtbot, view)
    assert not view.actor.GetVisibility()  # after the screenshot, too

    # the shown labels are the full mesh's: every face, the ground truth's colours, its legend
    assert w.document.current == doc.GROUND_TRUTH
    q = w.document.quantities[doc.GROUND_TRUTH]
    colours = view.shown_colours()
    assert colours.shape == (mesh.n_faces, 3)
    np.testing.assert_array_equal(colours, label_rgb(q.values, quantity_colours(q)))
    assert len(view.legend_entries()) == len(present_labels(q.values)) > 3
    # the proxy stands in with those colours, one take of them
    proxy_colours = np.asarray(view.proxy.poly.cell_data[view.actor.GetMapper().GetArrayName()])
    np.testing.assert_array_equal(proxy_colours, colours[view.proxy.source_face])

    # picking goes to the full mesh's face under the cursor (an independent ray cast says which)
    for seed in (0, 1):
        face, x, y = visible_face(view, mesh, seed=seed)
        click(qtbot, view, x, y)
        qtbot.waitUntil(lambda f=face: w.document.picked == f, timeout=5000)
    assert view.drawn == "picture"  # the pick marker alone does not redraw the mesh

    # the camera moves: the proxy at once, then a new picture of the full mesh
    before = len(drawn)
    view.plotter.renderer.GetActiveCamera().Azimuth(40)
    view.render()
    assert view.drawn == "proxy"
    moved = _picture_is_the_full_mesh(qtbot, view)
    assert np.abs(moved - picture).mean() > 1  # another view indeed
    assert "proxy" in drawn[before:]
    w.close()


def test_new_labels_on_a_big_mesh_reach_the_picture(qtbot, tmp_path, armadillo):
    """Segment's labels: the full mesh's colours change in place of the old ones, the proxy shows them
    until the worker's picture of them arrives, and that picture is the full mesh drawn here."""
    w = open_window(qtbot, settings_file(tmp_path))
    view = w.viewport
    w.open_mesh(armadillo)
    wait_idle(qtbot, w)
    _picture_is_the_full_mesh(qtbot, view)
    drawn = _record(view)
    labels = (np.arange(w.document.mesh.n_faces) // 5000) % 4  # four bands of labels
    w.document.set_edited(labels, names=("a", "b", "c", "d"))
    w.document.set_current(doc.EDITED)
    qtbot.waitUntil(lambda: "proxy" in drawn, timeout=5000)
    _picture_is_the_full_mesh(qtbot, view)
    q = w.document.quantities[doc.EDITED]
    np.testing.assert_array_equal(view.shown_colours(), label_rgb(labels, quantity_colours(q)))
    assert view.legend_entries() == ["a", "b", "c", "d"]
    # a screenshot (File > Screenshot) draws the full mesh here, as the picture shows it, and then the
    # picture is shown again
    image = capture(view, CaptureOptions(scale=1))
    assert np.abs(image.astype(int) - view.screenshot().astype(int)).mean() < 0.5
    view.render()
    assert view.drawn == "picture" and not view.actor.GetVisibility()
    wait_idle(qtbot, w)
    w.close()


def _stroke(qtbot, w, face, x, y) -> None:
    """A brush stroke dragged with the left button over display position (x, y) (VTK pixels)."""
    interactor = w.viewport.plotter.interactor
    qy = interactor.height() - 1 - y
    qtbot.mousePress(interactor, QtCore.Qt.LeftButton, pos=QtCore.QPoint(x, qy))
    for dx in (1, 2, 3):
        qtbot.mouseMove(interactor, QtCore.QPoint(x + dx, qy))
    qtbot.mouseRelease(interactor, QtCore.Qt.LeftButton, pos=QtCore.QPoint(x + 3, qy))
    QtWidgets.QApplication.processEvents()
    assert face in np.flatnonzero(w.editor.session.scribbled >= 0)


def _other_label(w, face) -> int:
    return int((w.document.edited[face] + 1) % len(w.document.edited_names))


def test_painting_a_big_mesh_draws_it_here_up_to_a_size(qtbot, tmp_path, armadillo, monkeypatch):
    """Edit mode on a big mesh of at most `viewport.PAINT_DIRECT_FACES` faces, on a machine that draws it
    fast enough: the GUI thread draws the full mesh, so a stroke shows at once at full detail (a proxy's
    cells are coarser than the brush); leaving the mode, the worker's picture again. Where two frames of it
    in a row take over `PAINT_FRAME_MS`, and above that size, the proxy stands in while painting, with the
    stroke's colours, and the worker's picture of the stroke follows."""
    monkeypatch.setattr(QtWidgets.QMessageBox, "question", lambda *a, **k: QtWidgets.QMessageBox.Discard)
    monkeypatch.setattr(viewport_module, "PAINT_FRAME_MS", 1e9)  # every frame fast enough
    w = open_window(qtbot, settings_file(tmp_path))
    view, d = w.viewport, w.document
    w.open_mesh(armadillo)
    wait_idle(qtbot, w)
    mesh = d.mesh
    assert PROXY_MIN_FACES < mesh.n_faces <= viewport_module.PAINT_DIRECT_FACES
    _picture_is_the_full_mesh(qtbot, view)

    w.docks["edit"].show()
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert w.editor.active() and d.current == doc.EDITED
    wait_idle(qtbot, w)
    view.render()
    assert view.drawn == "mesh" and view.actor.GetVisibility() and view.showing_full()
    drawn = _record(view)
    face, x, y = visible_face(view, mesh)
    before = np.asarray(view.plotter.screenshot(return_img=True)).astype(int)
    label = _other_label(w, face)
    w.edit_panel.choose_label(label)
    _stroke(qtbot, w, face, x, y)
    assert d.edited[face] == label
    np.testing.assert_array_equal(view.shown_colours(), w.editor.colours[d.edited])
    view.render()
    assert drawn and set(drawn) == {"mesh"}  # every render while painting drew the full mesh, here
    shown = np.asarray(view.plotter.screenshot(return_img=True)).astype(int)
    assert view.drawn == "mesh"
    row = shown.shape[0] - 1 - y  # the screenshot's first row is the top
    assert np.abs(shown[row - 2:row + 3, x - 2:x + 3] - before[row - 2:row + 3, x - 2:x + 3]).mean() > 10
    assert np.abs(shown - view.screenshot().astype(int)).mean() < 0.5  # as the full mesh is drawn

    # leaving the mode (the edits discarded): the proxy, then the worker's picture
    del drawn[:]
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert not w.editor.active()
    _picture_is_the_full_mesh(qtbot, view)
    assert "proxy" in drawn and "mesh" not in drawn[:drawn.index("picture")]
    assert not view.actor.GetVisibility()

    # frames too slow here (every one over a PAINT_FRAME_MS of 0) where the worker's last drawing was not:
    # two frames of the full mesh, then the proxy
    monkeypatch.setattr(viewport_module, "PAINT_FRAME_MS", 0.0)
    view.still_renderer().seconds = 0.0
    del drawn[:]
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert w.editor.active()
    wait_idle(qtbot, w)
    for _ in range(3):
        view.render()
    assert drawn.count("mesh") == 2 and drawn[-1] in ("proxy", "picture") and not view.actor.GetVisibility()
    label = _other_label(w, face)
    w.edit_panel.choose_label(label)
    _stroke(qtbot, w, face, x, y)
    assert d.edited[face] == label
    qtbot.waitUntil(lambda: drawn[-1] == "proxy", timeout=5000)
    assert drawn.count("mesh") == 2  # and never again on this mesh
    proxy_colours = np.asarray(view.proxy.poly.cell_data[view.actor.GetMapper().GetArrayName()])
    np.testing.assert_array_equal(proxy_colours, view.shown_colours()[view.proxy.source_face])
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert not w.editor.active()
    # the mesh opened again: the worker's drawings of it took longer than PAINT_FRAME_MS, so no frame of the
    # full mesh here at all in edit mode
    w.open_mesh(armadillo)
    wait_idle(qtbot, w)
    _picture_is_the_full_mesh(qtbot, view)
    assert view.still_renderer().seconds > 0
    mesh = d.mesh
    face, x, y = visible_face(view, mesh)  # the camera was reset
    del drawn[:]
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert w.editor.active()
    wait_idle(qtbot, w)
    _stroke(qtbot, w, face, x, y)
    qtbot.waitUntil(lambda: "proxy" in drawn, timeout=5000)
    assert "mesh" not in drawn
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert not w.editor.active()
    _picture_is_the_full_mesh(qtbot, view)
    monkeypatch.setattr(viewport_module, "PAINT_FRAME_MS", 1e9)

    # a mesh above the size: the proxy while painting, with the stroke's colours, then the picture
    monkeypatch.setattr(viewport_module, "PAINT_DIRECT_FACES", mesh.n_faces - 1)
    qtbot.mouseClick(w.edit_panel.edit_check, QtCore.Qt.LeftButton)
    assert w.editor.active()
    wait_idle(qtbot, w)
    view.render()
    assert view.drawn in ("proxy", "picture") and not view.actor.GetVisibility()
    _picture_is_the_full_mesh(qtbot, view)
    del drawn[:]
    label = _other_label(w, face)
    w.edit_panel.choose_label(label)
    _stroke(qtbot, w, face, x, y)
    assert d.edited[face] == label
    qtbot.waitUntil(lambda: "proxy" in drawn, timeout=5000)
    assert "mesh" not in drawn
    colours = view.shown_colours()
    np.testing.assert_array_equal(colours, w.editor.colours[d.edited])
    proxy_colours = np.asarray(view.proxy.poly.cell_data[view.actor.GetMapper().GetArrayName()])
    np.testing.assert_array_equal(proxy_colours, colours[view.proxy.source_face])
    _picture_is_the_full_mesh(qtbot, view)
    wait_idle(qtbot, w)
    w.close()


FALLBACK_SCRIPT = """
import sys
import numpy as np
from PySide6 import QtCore, QtWidgets
from bench.qt_wait import spin_until
from app.window import MainWindow

app = QtWidgets.QApplication([])
settings = QtCore.QSettings(sys.argv[2] + "/settings.ini", QtCore.QSettings.IniFormat)
w = MainWindow(settings=settings)
w.resize(790, 580)
w.show()
w.open_mesh(sys.argv[1])
spin_until(app, lambda: w.document.mesh is not None and not w.busy(), timeout_s=180)
view = w.viewport
spin_until(app, lambda: not view._still_ok, timeout_s=60)
view.render()
image = np.asarray(view.plotter.screenshot(return_img=True))
print("drawn", view.drawn, "actor", view.actor.GetVisibility(), "proxy", view._proxy_actor.GetVisibility(),
      "full", view.showing_full(), "background", view.plotter.renderer.GetTexturedBackground(),
      "spread", float(image.std()), "pictures", view.still_renderer().drawn, flush=True)
w.close()
"""


def test_without_egl_big_meshes_are_drawn_on_the_gui_thread(tmp_path, armadillo):
    """Where off-screen EGL cannot start (here: libEGL finds no vendor library), the worker says so instead
    of crashing the process in its first render, and the view draws the big mesh itself, as for a small one.
    A process of its own: libEGL reads the variable when it loads."""
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "no_vendor.json"),
               PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", FALLBACK_SCRIPT, str(armadillo), str(tmp_path)], env=env,
                          cwd=root, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "big meshes are drawn on the GUI thread (RuntimeError: no EGL context" in done.stderr
    line = next(line for line in done.stdout.splitlines() if line.startswith("drawn"))
    fields = line.split()
    values = dict(zip(fields[::2], fields[1::2]))
    assert values["drawn"] == "mesh" and values["actor"] == "1" and values["proxy"] == "0"
    assert values["full"] == "True" and values["background"] == "False" and values["pictures"] == "0"
    assert float(values["spread"]) > 5  # the mesh is on screen, not a blank view
