"""The viewer's real window under Xvfb (pytest-xvfb), driven with pytest-qt: open, quantities, picking,
export, errors, ground truth, side by side, drag and drop, recent files."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _gui import WAIT_MS, open_and_wait, open_window, settings_file, wait_idle
from _raycast import camera_ray, exact_first_hit
from PySide6 import QtCore, QtGui, QtWidgets  # noqa: E402

from app import document as doc  # noqa: E402
from sfcn_core.labels import UNLABELLED_COLOUR, palette, read_labels  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

pytestmark = pytest.mark.gui

from sfcn_core.resources import resource_path  # noqa: E402

SAMPLES = resource_path("samples")


@pytest.fixture
def settings(tmp_path):
    return settings_file(tmp_path)


@pytest.fixture
def window(qtbot, settings):
    return open_window(qtbot, settings)


@pytest.fixture
def sample_window(qtbot, window, sample_mesh_path):
    return open_and_wait(qtbot, window, sample_mesh_path)


def features_window(qtbot, window):
    """Segment with the bundled model(s): features, probabilities, labels."""
    assert window.current_model_path(), "no bundled model in resources/models"
    window.segment()
    wait_idle(qtbot, window)
    assert window.document.features is not None, window.last_error
    return window


def test_open_sample_title_status_recent_and_ground_truth_beside(sample_window, sample_mesh_path, settings):
    w = sample_window
    mesh = load_mesh(sample_mesh_path)
    assert sample_mesh_path.name in w.windowTitle()
    status = w.mesh_status.text()
    assert f"{mesh.n_faces:,} faces" in status and f"{mesh.n_vertices:,} vertices" in status
    assert f"{mesh.n_components} component" in status
    assert w.recent_files() == [str(sample_mesh_path.resolve())]
    assert QtCore.QSettings(settings.fileName(), QtCore.QSettings.IniFormat).value("recentFiles") is not None
    # the PSB label file beside the mesh is found and shown as ground truth
    truth = read_labels(SAMPLES / "human_9_labels.txt", mesh)
    q = w.document.quantities[doc.GROUND_TRUTH]
    np.testing.assert_array_equal(q.values, truth.labels)
    assert list(q.label_names) == truth.names
    assert w.document.current == doc.GROUND_TRUTH
    # the view shows the ground truth in the files' palette, unlabelled faces aside
    np.testing.assert_array_equal(w.viewport.shown_colours(), palette(len(truth.names))[truth.labels])
    assert w.viewport.poly.n_cells == mesh.n_faces


def test_switch_every_quantity(qtbot, sample_window):
    w = features_window(qtbot, sample_window)
    combo = w.display_panel.quantity_combo
    names = [combo.itemData(i) for i in range(combo.count()) if combo.itemText(i)]
    assert len(names) >= 1 + 1 + 95  # surface, ground truth, every feature channel
    poly_before = w.viewport.poly
    mapper = w.viewport.actor.GetMapper()
    for i in range(combo.count()):
        name = combo.itemData(i)
        if not combo.itemText(i):
            continue  # a separator
        combo.setCurrentIndex(i)
        assert w.document.current == (name or "")
        if not name:
            assert not mapper.GetScalarVisibility()
            continue
        q = w.document.quantities[name]
        assert mapper.GetScalarVisibility() and mapper.GetArrayName() == f"q:{name}"
        shown = np.asarray(w.viewport.poly.cell_data[f"q:{name}"])
        if q.kind == doc.CATEGORICAL:
            colours = q.colours if q.colours is not None else palette(max(len(q.label_names), 1))
            expected = np.where((q.values >= 0)[:, None], colours[np.maximum(q.values, 0)], UNLABELLED_COLOUR)
            np.testing.assert_array_equal(shown, expected)
            present = [q.label_names[i].split("/")[-1] for i in np.unique(q.values[q.values >= 0])]
            assert w.viewport.legend_entries() == present
        else:
            np.testing.assert_allclose(shown, q.values)
            # the quantity's own range, symmetric about 0 for a signed field (app.colouring's default)
            from app.colouring import colour_range, default_colouring

            expected = colour_range(q.values, default_colouring(q.values), q.colour_range())
            np.testing.assert_allclose(mapper.GetScalarRange(), expected, rtol=1e-6)
            assert w.viewport._scalar_bar.GetVisibility()
    from sfcn_core.features import CHANNEL_NAMES, face_field

    for name in ("agd", "shape_context[7]", "spin_image[63]"):
        assert name in CHANNEL_NAMES
        np.testing.assert_allclose(w.document.quantities[name].values, face_field(w.document.features, name))
    assert w.viewport.poly is poly_before  # switching never rebuilt the mesh


def test_pick_face_shows_its_histograms(qtbot, sample_window):
    """A click on a face picks the triangle an independent ray cast hits first there."""
    w = features_window(qtbot, sample_window)
    mesh = w.document.mesh
    view = w.viewport.plotter
    width, height = view.interactor.width(), view.interactor.height()
    rng = np.random.default_rng(0)
    chosen = None
    for face in rng.choice(np.argsort(mesh.face_areas)[-500:], 60, replace=False):
        x, y = w.viewport.face_display_position(int(face))
        if not (5 < x < width - 5 and 5 < y < height - 5):
            continue
        origin, direction = camera_ray(w.viewport.plotter.renderer, x, y)
        hit = exact_first_hit(mesh.triangles, origin, direction)
        if hit == face:
            chosen = (int(face), x, y)
            break
    assert chosen is not None, "no visible face found to click"
    face, x, y = chosen
    qtbot.mouseClick(view.interactor, QtCore.Qt.LeftButton, pos=QtCore.QPoint(x, height - 1 - y))
    qtbot.waitUntil(lambda: w.document.picked >= 0, timeout=5000)
    assert w.document.picked == face
    from sfcn_core.features import face_histograms

    shape_context, spin_image = face_histograms(w.document.features, face)
    np.testing.assert_array_equal(w.pick_panel.shape_context_map.values, shape_context)
    np.testing.assert_array_equal(w.pick_panel.spin_image_map.values, spin_image)
    assert w.pick_panel.shape_context_map.values.shape == (5, 6)
    assert w.pick_panel.spin_image_map.values.shape == (8, 8)
    shown = next(w.document.quantities[n] for n in (doc.REFINED, doc.PREDICTED, doc.GROUND_TRUTH)
                 if n in w.document.quantities)  # the panel names the most refined labelling there is
    assert w.pick_panel.label_text == shown.label_names[shown.values[face]].split("/")[-1]
    assert f"face {face}" in w.pick_panel.info.text()
    np.testing.assert_allclose(w.pick_panel.bars.values, w.document.probabilities[face])  # the bar chart
    assert w.pick_panel.bars.names == [n.split("/")[-1] for n in w.document.label_names]
    assert w.viewport._highlight is not None


def test_export_ply_seg_png_read_back(qtbot, sample_window, tmp_path):
    import pyvista as pv
    import trimesh

    w = sample_window
    labels, names = w.document.shown_labels()
    ply = tmp_path / "out.ply"
    assert w.export("ply", ply), w.last_error
    loaded = trimesh.load(str(ply), process=False)
    np.testing.assert_array_equal(np.asarray(loaded.metadata["_ply_raw"]["face"]["data"]["label"]).reshape(-1),
                                  w.document.mesh.to_source_faces(labels))
    header = ply.read_bytes().split(b"end_header")[0].decode()
    assert [ln.split(" ", 3)[3] for ln in header.splitlines() if ln.startswith("comment label ")] == names
    colours = np.asarray(pv.read(str(ply)).cell_data["RGB"])
    np.testing.assert_array_equal(colours, w.viewport.shown_colours())  # the file carries the colours shown
    seg = tmp_path / "out.seg"
    assert w.export("seg", seg), w.last_error
    np.testing.assert_array_equal(np.loadtxt(seg, dtype=np.int64), w.document.mesh.to_source_faces(labels))
    png = tmp_path / "out.png"
    assert w.export("png", png), w.last_error
    image = QtGui.QImage(str(png))
    assert image.width() == w.viewport.plotter.interactor.width() and image.height() > 100
    pixels = np.asarray(pv.read(str(png)).active_scalars)
    assert len(np.unique(pixels.reshape(len(pixels), -1), axis=0)) > 20  # a rendered mesh, not a blank
    assert not list(tmp_path.glob(".*.part"))  # no temporary files left behind


def test_export_dialog_offers_every_kind_adds_the_suffix_and_refuses_a_missing_folder(qtbot, sample_window, tmp_path):
    """The File > Export labels dialog as a user drives it: pick the .vtp filter with the keyboard, type a
    name without a suffix, press Enter; then a name in a folder that does not exist."""
    import pyvista as pv

    from app.export import FILTERS, LABEL_KINDS

    w = sample_window
    labels, _ = w.document.shown_labels()  # the ground truth found beside the sample
    assert w.export_action.isEnabled()
    w.export_action.trigger()
    dialog = w.export_file_dialog
    qtbot.waitExposed(dialog)
    assert dialog.nameFilters() == [FILTERS[k] for k in LABEL_KINDS] and dialog.selectedNameFilter() == FILTERS["ply"]
    combo = dialog.findChild(QtWidgets.QComboBox, "fileTypeCombo")
    combo.setFocus()
    qtbot.keyClick(combo, QtCore.Qt.Key_Down)  # ply -> vtp, as a user steps through the list
    assert dialog.selectedNameFilter() == FILTERS["vtp"]
    out = tmp_path / "out"
    out.mkdir()
    dialog.setDirectory(str(out))  # where the user browses to
    name = dialog.findChild(QtWidgets.QLineEdit, "fileNameEdit")
    name.setFocus()
    name.selectAll()
    qtbot.keyClicks(name, "shape")
    qtbot.keyClick(name, QtCore.Qt.Key_Return)
    qtbot.waitUntil(lambda: (out / "shape.vtp").exists(), timeout=10_000)
    assert sorted(p.name for p in out.iterdir()) == ["shape.vtp"]  # no suffix-less file, no temporary
    grid = pv.read(str(out / "shape.vtp"))
    np.testing.assert_array_equal(grid.cell_data["label"], w.document.mesh.to_source_faces(labels))
    assert w.statusBar().currentMessage() == f"wrote {out / 'shape.vtp'}"
    assert w.last_error == ""

    # the next export offers the format chosen last; a folder that does not exist is refused, not created
    w.export_action.trigger()
    dialog = w.export_file_dialog
    qtbot.waitExposed(dialog)
    assert dialog.selectedNameFilter() == FILTERS["vtp"]
    dialog.setDirectory(str(out))
    missing = out / "typo" / "shape"
    name = dialog.findChild(QtWidgets.QLineEdit, "fileNameEdit")
    name.setFocus()
    name.selectAll()
    qtbot.keyClicks(name, "typo/shape")
    qtbot.keyClick(name, QtCore.Qt.Key_Return)
    qtbot.waitUntil(lambda: w.error_box is not None and w.error_box.isVisible(), timeout=10_000)
    assert w.error_box.windowTitle() == "Export failed"
    assert w.error_box.text() == f"{missing}.vtp: the folder {missing.parent} does not exist"
    assert not missing.parent.exists() and sorted(p.name for p in out.iterdir()) == ["shape.vtp"]


def test_ground_truth_panel_shows_area_weighted_and_per_face_accuracy(qtbot, sample_window):
    """The panel's figures are those of the labels shown, computed here by hand: the share of the labelled
    area (area-weighted) and of the labelled faces (per face) where the label equals the ground truth."""
    import re

    w = features_window(qtbot, sample_window)
    d = w.document
    truth = d.truth_in_model_ids()
    labelled = truth >= 0
    areas = d.mesh.face_areas
    text = w.truth_panel.accuracy_label.text()
    assert "area-weighted" in text and "per face" in text
    cells = {row[0]: row[1:] for row in re.findall(r"<tr><td>(\w+)&nbsp;</td><td[^>]*><b>([^<]*)</b></td>"
                                                   r"<td[^>]*>([^<]*)</td></tr>", text)}
    assert list(cells) == ["predicted", "refined"]
    for row, name, labels in (("predicted", doc.PREDICTED, d.predicted), ("refined", doc.REFINED, d.refined)):
        right = (labels == truth) & labelled
        area = areas[right].sum() / areas[labelled].sum()
        face = right.sum() / labelled.sum()
        assert cells[row] == (f"{100 * area:.2f}%", f"{100 * face:.2f}%")
        assert w.truth_panel.accuracies[name] == pytest.approx(area, abs=1e-12)
        assert w.truth_panel.face_accuracies[name] == pytest.approx(face, abs=1e-12)
    assert cells["refined"][0] != cells["refined"][1]  # two figures, not one shown twice


def test_broken_file_shows_error_and_keeps_mesh(qtbot, sample_window, tmp_path):
    w = sample_window
    before = w.document.mesh
    broken = tmp_path / "broken.off"
    broken.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 9\n")
    w.open_mesh(broken)
    qtbot.waitUntil(lambda: w.error_box is not None and w.error_box.isVisible(), timeout=WAIT_MS)
    assert str(broken) in w.error_box.text() and str(broken) in w.last_error
    assert w.document.mesh is before
    assert "human_9" in w.windowTitle()
    assert w.viewport.poly.n_cells == before.n_faces
    assert w.recent_files() == [str(Path(before.path).resolve())]
    w.error_box.close()


def test_bad_ground_truth_file_is_refused(qtbot, sample_window, tmp_path):
    w = sample_window
    bad = tmp_path / "bad.seg"
    bad.write_text("0\n1\n")  # two lines for thousands of faces
    job = w.load_ground_truth(bad)  # read off the GUI thread
    qtbot.waitUntil(lambda: w.error_box is not None and w.error_box.isVisible(), timeout=WAIT_MS)
    assert job.outcome == "succeeded"  # the read ran; the file was refused when shown
    assert str(bad) in w.last_error and "has 2 face labels" in w.last_error
    assert w.document.ground_truth.path.endswith("human_9_labels.txt")
    w.error_box.close()


def test_ground_truth_panel_says_what_made_a_labelled_ply(qtbot, sample_window, tmp_path):
    """A labelled PLY written with `made_by` lines, loaded as ground truth: the file's name in the panel, its
    lines in the name's tooltip; a PSB file's tooltip is its path alone, a .seg's says its base rule."""
    from sfcn_core.labels import read_labels, write_labels

    w = sample_window
    original = w.document.ground_truth.path
    truth = read_labels(original, w.document.mesh)
    ply = tmp_path / "made.ply"
    write_labels(ply, w.document.mesh, truth.labels, truth.names, "Human",
                 made_by=["sfcn 9.9", "model m.safetensors sha256:0123456789ab", "graph cut smoothness 3"])
    for path, tip in ((ply, [str(ply), "made by: sfcn 9.9", "made by: model m.safetensors sha256:0123456789ab",
                             "made by: graph cut smoothness 3"]), (Path(original), [original])):
        w.load_ground_truth(path)
        qtbot.waitUntil(lambda p=path: not w.busy() and w.document.ground_truth.path == str(p), timeout=WAIT_MS)
        assert w.truth_panel.file_label.text() == path.name
        assert w.truth_panel.file_label.toolTip().splitlines() == tip
    np.testing.assert_array_equal(w.document.ground_truth.labels, truth.labels)
    seg = tmp_path / "truth.seg"
    write_labels(seg, w.document.mesh, truth.labels, truth.names)
    w.load_ground_truth(seg)
    qtbot.waitUntil(lambda: not w.busy() and w.document.ground_truth.path == str(seg), timeout=WAIT_MS)
    assert w.truth_panel.file_label.toolTip().splitlines()[1].startswith("per file: 0-based if it has a 0")
    w.load_ground_truth(original)
    qtbot.waitUntil(lambda: not w.busy() and w.document.ground_truth.path == original, timeout=WAIT_MS)


def test_side_by_side_shares_one_camera(qtbot, sample_window):
    w = sample_window
    w.document.set_current("")
    w.set_side_by_side(True)
    left = w.compare_viewport
    assert left is not None and left.isVisible()
    assert left.quantity is w.document.quantities[doc.GROUND_TRUTH]
    assert left.poly is w.viewport.poly  # one dataset, two colourings
    camera = w.viewport.plotter.renderer.GetActiveCamera()
    camera.Azimuth(40)
    camera.Elevation(10)
    np.testing.assert_allclose(left.plotter.renderer.GetActiveCamera().GetPosition(), camera.GetPosition())
    w.set_side_by_side(False)
    assert not left.isVisible()


def _legend_pixels(viewport):
    """(x0, y0, x1, y1) of the legend box in display pixels, after a render."""
    viewport.render()
    box, renderer = viewport._legend_box, viewport.plotter.renderer
    x0, y0 = box.GetPositionCoordinate().GetComputedDisplayValue(renderer)
    x1, y1 = box.GetPosition2Coordinate().GetComputedDisplayValue(renderer)
    return x0, y0, x1, y1


def test_legend_keeps_its_size_in_pixels(qtbot, sample_window):
    """The ground truth's 8 labels: entries LEGEND_ENTRY_PX tall in the top-left corner of a view with room
    for them (the box scales its text to the box; it was sized in fractions of the view, so its text grew
    and shrank with the window). In a small window and side by side it shrinks (to LEGEND_MIN_ENTRY_PX at
    least) and may take another corner, so as not to cover the mesh (issue #22 bug 8: test_app_controls)."""
    from app.viewport import LEGEND_ENTRY_PX, LEGEND_MIN_ENTRY_PX

    w = sample_window
    assert w.document.current == doc.GROUND_TRUTH and len(w.viewport.legend_entries()) == 8
    sizes = []
    for width, height, side in ((790, 580, False), (560, 420, False), (790, 580, True)):
        w.resize(width, height)
        w.set_side_by_side(side)
        qtbot.wait(50)
        for view in [w.viewport] + ([w.compare_viewport] if side else []):
            x0, y0, x1, y1 = _legend_pixels(view)
            view_width, view_height = view.plotter.renderer.GetSize()
            if not sizes:  # room enough: full size, top left
                assert y1 - y0 == pytest.approx(8 * LEGEND_ENTRY_PX, abs=2)
                assert x0 == pytest.approx(8, abs=2) and view_height - y1 == pytest.approx(8, abs=2)
            assert 8 * LEGEND_MIN_ENTRY_PX - 2 <= y1 - y0 <= 8 * LEGEND_ENTRY_PX + 2
            assert min(x0, view_width - x1) == pytest.approx(8, abs=2)  # in a corner
            assert min(y0, view_height - y1) == pytest.approx(8, abs=2)
            sizes.append(x1 - x0)
    # as wide as the longest name needs ("lowerleg": 8 characters), narrower only where the view is narrow
    assert sizes[0] == pytest.approx(LEGEND_ENTRY_PX * (1.5 + 0.55 * 8), abs=2)
    assert all(size <= sizes[0] + 1 for size in sizes)
    w.set_side_by_side(False)


def test_drop_a_mesh_and_recent_files(qtbot, sample_window):
    w = sample_window
    other = SAMPLES / "glasses_52.off"
    mime = QtCore.QMimeData()
    mime.setUrls([QtCore.QUrl.fromLocalFile(str(other))])
    event = QtGui.QDropEvent(QtCore.QPointF(10, 10), QtCore.Qt.CopyAction, mime, QtCore.Qt.LeftButton,
                             QtCore.Qt.NoModifier)
    w.dropEvent(event)
    wait_idle(qtbot, w)
    assert w.document.mesh.name == "glasses_52.off"
    assert w.document.ground_truth.path.endswith("glasses_52_labels.txt")
    assert w.recent_files()[:2] == [str(other.resolve()), str((SAMPLES / "human_9.off").resolve())]
    assert [a.toolTip() for a in w.recent_menu.actions()][:2] == w.recent_files()[:2]


def test_command_line_opens_mesh_labels_and_model(qtbot, tmp_path, monkeypatch, sample_mesh_path):
    """`sfcn-viewer MESH --labels FILE --model M` through app.main (the event loop is pytest-qt's), with a
    throw-away settings file."""
    from app import main as app_main

    seg = Path(__file__).resolve().parents[2] / "shared" / "data" / "psb_human_seg" / "9.seg"
    model = tmp_path / "not_a_model.safetensors"
    model.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    monkeypatch.setenv(app_main.SETTINGS_ENV, str(tmp_path / "cli_settings.ini"))
    w = app_main.launch([str(sample_mesh_path), "--labels", str(seg), "--model", str(model)])
    qtbot.addWidget(w)
    qtbot.waitUntil(lambda: not w.busy() and w.document.ground_truth is not None, timeout=WAIT_MS)
    assert "human_9.off" in w.windowTitle()
    assert w.document.ground_truth.path == str(seg)  # --labels wins over the file beside the mesh
    assert w.document.ground_truth.names[0] == "segment_0"
    assert str(model) in w.last_error  # the broken model file is refused with its name
    assert w.settings.fileName() == str(tmp_path / "cli_settings.ini")
    assert w.model_panel.model_combo.findData(str(model.resolve())) < 0
    w.error_box.close()


def test_errors_are_shown_as_raised(qtbot, window, tmp_path):
    """A user error from a worker (the model file's) and from an export reaches the message box word for
    word, with no type name or traceback added."""
    from sfcn_core.errors import SFCNError
    from sfcn_core.pipeline import load_models

    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    with pytest.raises((SFCNError, ValueError)) as raised:
        load_models([str(bad)])
    window.add_model(bad)
    qtbot.waitUntil(lambda: window.error_box is not None and window.error_box.isVisible(), timeout=WAIT_MS)
    assert window.error_box.text() == window.last_error == str(raised.value)
    assert window.error_box.windowTitle() == "Cannot load the model"
    assert window.model_panel.model_combo.findData(str(bad.resolve())) < 0
    assert str(bad.resolve()) not in (window.settings.value("userModels", []) or [])
    assert not window.export("ply", tmp_path / "nothing.ply")  # no mesh, so no labels
    assert window.error_box.windowTitle() == "Export failed"
    assert window.error_box.text() == "nothing to export: segment the mesh or load ground truth first"
    assert not (tmp_path / "nothing.ply").exists()
    window.error_box.close()


def test_about_says_the_release_and_what_runs_it(qtbot, window):
    """Help > About: the citations, and the lines a bug report needs (the release, Python, Qt, VTK)."""
    import platform

    from vtkmodules.vtkCommonCore import vtkVersion

    import sfcn_core

    window.about_action.trigger()
    text = window.about_box.text()
    assert f"Version {sfcn_core.__version__}:" in text and f"Python {platform.python_version()}" in text
    assert f"Qt {QtCore.qVersion()}" in text and f"VTK {vtkVersion.GetVTKVersion()}" in text
    assert "Shape Fully Convolutional Networks" in text and "MeshCNN" in text
    window.about_box.close()
