"""The 3D view: one `QtInteractor` showing one PolyData per mesh, coloured by the current quantity.

The PolyData is built once per mesh, its cells in `Mesh.faces` order (cell id = face index). A quantity
becomes one cell array the first time it is shown; switching only points the mapper at another array,
so it is instant. Categorical quantities are stored as RGB colours (from `sfcn_core.labels.palette`) with
a legend of label names; scalar ones as floats through a viridis lookup table with a scalar bar.
"""
from __future__ import annotations

import numpy as np
import pyvista as pv
from PySide6 import QtCore, QtWidgets
from pyvistaqt import QtInteractor
from vtkmodules.vtkCommonDataModel import vtkStaticCellLocator
from vtkmodules.vtkRenderingAnnotation import vtkLegendBoxActor, vtkScalarBarActor
from vtkmodules.vtkRenderingCore import vtkCellPicker

from sfcn_core.labels import UNLABELLED_COLOUR, palette, strip_category  # the files' colours, grey for -1

from .document import CATEGORICAL, Quantity

SURFACE_COLOUR = (0.82, 0.82, 0.80)
BACKGROUND = ("#3a3f4b", "#1c1e24")
CLICK_TOLERANCE_PX = 4
LEGEND_ENTRY_PX = 22  # height of one legend entry in pixels: text about as large as the panel's


def quantity_colours(q: Quantity) -> np.ndarray:
    """(L, 3) uint8 colours of a categorical quantity's label ids."""
    n = max(len(q.label_names), int(q.values.max()) + 1 if q.values.size else 0, 1)
    colours = q.colours if q.colours is not None else palette(n)
    if colours.shape[0] < n:
        colours = np.concatenate([colours, palette(n)[colours.shape[0]:]])
    return colours


def make_polydata(mesh) -> pv.PolyData:
    """The PolyData of a mesh, cells in `Mesh.faces` order (no GL: may be built on a worker thread)."""
    return pv.PolyData.from_regular_faces(mesh.vertices, mesh.faces)


class Viewport(QtWidgets.QWidget):
    """A 3D view of the document's mesh. Emits `facePicked(face)` on a click (not a drag) on the surface."""

    facePicked = QtCore.Signal(int)
    filesDropped = QtCore.Signal(list)  # local paths dropped on the view, for the window to open
    # the edit mode's brush (`set_painting`): the face and world point (3,) under the cursor as the left
    # button goes down and while it is dragged (face -1: off the surface), then the release
    paintPressed = QtCore.Signal(int, object)
    paintMoved = QtCore.Signal(int, object)
    paintReleased = QtCore.Signal()

    def __init__(self, parent=None, title: str = ""):
        super().__init__(parent)
        # no multisampling: with software OpenGL (llvmpipe) it multiplies each frame's cost (BENCHMARKS.md, "Viewer")
        self.plotter = QtInteractor(self, auto_update=False, multi_samples=0)
        self.plotter.set_background(BACKGROUND[0], top=BACKGROUND[1])
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self._title = QtWidgets.QLabel(title)
        self._title.setAlignment(QtCore.Qt.AlignCenter)
        self._title.setVisible(bool(title))
        layout.addWidget(self._title)
        layout.addWidget(self.plotter.interactor, 1)
        # the render widget's own key and drop handling goes: VTK's keys (`3` stereo, `w`/`s`, `q` closes the
        # plotter, ...) are not the app's, and pyvistaqt's drop adds a file as an extra actor
        self.plotter.interactor.installEventFilter(self)
        self.poly: pv.PolyData | None = None
        self.actor = None
        self.quantity: Quantity | None = None
        self._arrays: dict[str, tuple] = {}  # cell-array name -> the (values, colours) it was made from
        self._edges = False
        self._wireframe = False
        self._highlight = None
        self._marker = None
        self._partners: list[Viewport] = []
        self._scalar_bar = vtkScalarBarActor()
        self._scalar_bar.SetNumberOfLabels(5)
        self._scalar_bar.SetMaximumWidthInPixels(90)
        self._scalar_bar.SetPosition(0.88, 0.1)
        self._scalar_bar.SetPosition2(0.1, 0.8)
        for text in (self._scalar_bar.GetLabelTextProperty(), self._scalar_bar.GetTitleTextProperty()):
            text.SetItalic(False)
            text.SetBold(False)
            text.SetShadow(False)
            text.SetColor(0.92, 0.92, 0.92)
        self._scalar_bar.SetTitleRatio(0.4)
        self._scalar_bar.SetVerticalTitleSeparation(6)
        self._scalar_bar.SetLabelFormat("%.3g")
        self._scalar_bar.VisibilityOff()
        self.plotter.renderer.AddViewProp(self._scalar_bar)
        self._lut = pv.LookupTable("viridis")
        self._legend_box = vtkLegendBoxActor()
        self._legend_box.SetNumberOfEntries(0)
        self._legend_box.UseBackgroundOn()
        self._legend_box.SetBackgroundColor(0.12, 0.13, 0.16)
        self._legend_box.SetBackgroundOpacity(0.6)
        self._legend_box.BorderOff()
        self._legend_box.GetEntryTextProperty().SetColor(0.95, 0.95, 0.95)
        self._legend_box.GetEntryTextProperty().SetShadow(False)
        self._legend_box.VisibilityOff()
        self.plotter.renderer.AddViewProp(self._legend_box)
        self._legend_chars = 0
        self.plotter.renderer.AddObserver("StartEvent", self._place_legend)
        # a square centred on the origin inside unused corner points at +-0.5: the legend scales the symbol by
        # its bounds, so the margin keeps the square off the text
        square = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
        self._legend_symbol = pv.PolyData(np.vstack([0.35 * square, 0.5 * square]), faces=np.array([4, 0, 1, 2, 3]))
        self._render_timer = QtCore.QTimer(self)
        self._render_timer.setSingleShot(True)
        self._render_timer.setInterval(0)
        self._render_timer.timeout.connect(self._render_now)
        self._picker = vtkCellPicker()
        self._picker.SetTolerance(0.0005)
        self._picker.PickFromListOn()
        self._press_at = None
        self._painting = False  # the edit mode: the left button paints instead of turning the camera
        self._locator = None  # the picker's cell locator while painting (a pick per dab)
        self._paint_down = False
        iren = self.plotter.iren
        iren.add_observer("LeftButtonPressEvent", self._on_press)
        iren.add_observer("LeftButtonReleaseEvent", self._on_release)
        for event in ("InteractionEvent", "EndInteractionEvent", "MouseWheelForwardEvent", "MouseWheelBackwardEvent"):
            iren.add_observer(event, self._sync_partners)

    def eventFilter(self, obj, event) -> bool:
        """Keys pressed in the render widget reach the window's shortcuts only (Qt dispatches those first);
        a drag of local files is accepted and its drop emitted as `filesDropped`."""
        if obj is not self.plotter.interactor:
            return False
        kind = event.type()
        if kind in (QtCore.QEvent.KeyPress, QtCore.QEvent.KeyRelease):
            return True
        if self._painting and kind in (QtCore.QEvent.MouseButtonPress, QtCore.QEvent.MouseMove,
                                       QtCore.QEvent.MouseButtonRelease, QtCore.QEvent.MouseButtonDblClick):
            return self._paint_event(event)
        if kind in (QtCore.QEvent.DragEnter, QtCore.QEvent.DragMove, QtCore.QEvent.Drop):
            paths = [u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()]
            if paths:
                event.acceptProposedAction()
                if kind == QtCore.QEvent.Drop:
                    self.filesDropped.emit(paths)
            else:
                event.ignore()
            return True
        return False

    # -- the edit mode's brush --------------------------------------------------------------
    def set_painting(self, on: bool) -> None:
        """Edit mode: a left-button press and drag emits `paintPressed`, `paintMoved` and `paintReleased`
        instead of turning the camera (Alt + left button, the middle button and the wheel still move it)."""
        self._painting = bool(on)
        self._paint_down = False
        if on and self._locator is None and self.poly is not None:
            # a pick per mouse move: without a locator the picker tests every cell
            locator = vtkStaticCellLocator()
            locator.SetDataSet(self.poly)
            locator.SetUseExistingSearchStructure(True)  # recolouring cells modifies the PolyData: keep it
            locator.BuildLocator()
            self._picker.AddLocator(locator)
            self._locator = locator

    def _paint_event(self, event) -> bool:
        """A mouse event in edit mode: True when the brush took it (VTK does not see it)."""
        kind = event.type()
        if kind == QtCore.QEvent.MouseButtonRelease:
            if self._paint_down and event.button() == QtCore.Qt.LeftButton:
                self._paint_down = False
                self.paintReleased.emit()
                return True
            return False
        if kind == QtCore.QEvent.MouseMove:
            if not self._paint_down:
                return False
            face, point = self.pick_point(*self._display_of(event))
            self.paintMoved.emit(face, point)
            return True
        if event.button() != QtCore.Qt.LeftButton or event.modifiers() & QtCore.Qt.AltModifier:
            return False
        self._paint_down = True
        face, point = self.pick_point(*self._display_of(event))
        self.paintPressed.emit(face, point)
        return True

    def _display_of(self, event) -> tuple[int, int]:
        """A Qt mouse event's position in VTK display pixels (origin bottom left), as pyvistaqt converts it."""
        widget = self.plotter.interactor
        ratio = widget.devicePixelRatioF()
        pos = event.position()
        return int(round(pos.x() * ratio)), int(round((widget.height() - pos.y() - 1) * ratio))

    def pick_point(self, x: int, y: int) -> tuple[int, np.ndarray | None]:
        """(face, world point (3,)) under display position (x, y) (VTK pixels, origin bottom left), or
        (-1, None) off the surface."""
        face = self.pick_display(x, y)
        if face < 0:
            return -1, None
        return face, np.array(self._picker.GetPickPosition(), dtype=np.float64)

    def update_labels(self, q: Quantity, faces: np.ndarray) -> bool:
        """Recolour only ``faces`` (K,) of the shown categorical quantity after ``q`` (the same quantity
        with new values) replaced it: a brush dab changes a few hundred faces, and copying all F colours to
        VTK each time would cost more. False (nothing done) when ``q`` is not what is shown, or its colours
        or legend changed: then `show_quantity`."""
        shown = self.quantity
        if (shown is None or shown.name != q.name or q.kind != CATEGORICAL or shown.colours is not q.colours
                or shown.label_names != q.label_names):
            return False
        name = f"q:{q.name}"
        if name not in self._arrays or self.poly is None:
            return False
        n = len(q.label_names) + 1
        if not np.array_equal(np.bincount(q.values[q.values >= 0], minlength=n) > 0,
                              np.bincount(shown.values[shown.values >= 0], minlength=n) > 0):
            return False  # the legend lists another set of labels
        array = self.poly.cell_data[name]  # a view of VTK's array
        colours = quantity_colours(q)
        values = q.values[faces]
        array[faces] = np.where((values >= 0)[:, None], colours[np.clip(values, 0, len(colours) - 1)],
                                UNLABELLED_COLOUR)
        self.poly.GetCellData().GetArray(name).Modified()
        self._arrays[name] = (q.values, q.colours)
        self.quantity = q
        self.request_render()
        return True

    # -- mesh ------------------------------------------------------------------------------
    def set_mesh(self, mesh, poly: pv.PolyData | None = None) -> None:
        """Build (or share) the PolyData of ``mesh``; the camera is reset."""
        self.plotter.clear_actors()
        self._legend_box.VisibilityOff()
        self._highlight = self._marker = None
        self._arrays = {}
        self.quantity = None
        self.poly = poly if poly is not None else make_polydata(mesh)
        self.actor = self.plotter.add_mesh(
            self.poly, color=SURFACE_COLOUR, show_edges=self._edges, edge_color="#303030", line_width=0.5,
            lighting=True, pickable=True, reset_camera=False, name="mesh", render=False,
        )
        if self._wireframe:
            self.actor.GetProperty().SetRepresentationToWireframe()
        mapper = self.actor.GetMapper()
        mapper.SetScalarModeToUseCellFieldData()
        mapper.ScalarVisibilityOff()
        self._picker.InitializePickList()
        self._picker.AddPickList(self.actor)
        self._picker.RemoveAllLocators()
        self._locator = None
        if self._painting:
            self.set_painting(True)
        self._scalar_bar.VisibilityOff()
        for prop in (self._scalar_bar, self._legend_box):  # clearing may have taken them
            if not self.plotter.renderer.HasViewProp(prop):
                self.plotter.renderer.AddViewProp(prop)
        self.reset_camera()

    # -- quantities ------------------------------------------------------------------------
    def _array_for(self, q: Quantity) -> str:
        name = f"q:{q.name}"
        made_of = self._arrays.get(name)
        if made_of is None or made_of[0] is not q.values or made_of[1] is not q.colours:
            if q.kind == CATEGORICAL:
                colours = quantity_colours(q)
                rgb = np.where((q.values >= 0)[:, None], colours[np.clip(q.values, 0, len(colours) - 1)],
                               UNLABELLED_COLOUR)
                self.poly.cell_data[name] = rgb.astype(np.uint8)
            else:
                self.poly.cell_data[name] = np.ascontiguousarray(q.values, dtype=np.float32)
            self._arrays[name] = (q.values, q.colours)
        return name

    def show_quantity(self, q: Quantity | None) -> None:
        """Colour the surface by ``q`` (None: plain surface)."""
        if self.actor is None:
            return
        mapper = self.actor.GetMapper()
        self.quantity = q
        self._legend_box.VisibilityOff()
        if q is None:
            mapper.ScalarVisibilityOff()
            self._scalar_bar.VisibilityOff()
        elif q.kind == CATEGORICAL:
            mapper.SelectColorArray(self._array_for(q))
            mapper.SetColorModeToDirectScalars()
            mapper.ScalarVisibilityOn()
            self._scalar_bar.VisibilityOff()
            colours = quantity_colours(q)
            present = np.unique(q.values[q.values >= 0])
            entries = [(strip_category(q.label_names[i]) if i < len(q.label_names) else f"label {i}",
                        colours[i] / 255.0) for i in present]
            self._set_legend(entries)
        else:
            mapper.SelectColorArray(self._array_for(q))
            mapper.SetColorModeToMapScalars()
            mapper.SetLookupTable(self._lut)
            lo, hi = q.colour_range()
            mapper.SetScalarRange(lo, hi)
            mapper.SetUseLookupTableScalarRange(False)
            mapper.ScalarVisibilityOn()
            self._lut.SetRange(lo, hi)
            self._scalar_bar.SetLookupTable(self._lut)
            self._scalar_bar.SetTitle(q.name)
            self._scalar_bar.VisibilityOn()
        self.request_render()

    def _set_legend(self, entries) -> None:
        box = self._legend_box
        box.SetNumberOfEntries(len(entries))
        for i, (text, colour) in enumerate(entries):
            box.SetEntry(i, self._legend_symbol, str(text), tuple(float(c) for c in colour))
        self._legend_chars = max((len(str(text)) for text, _ in entries), default=0)
        self._place_legend()
        box.SetVisibility(bool(entries))

    def _place_legend(self, *_) -> None:
        """Keep the legend's entries LEGEND_ENTRY_PX tall in the top-left corner, whatever the view's size
        (the box scales its text to fit, so a box sized in viewport fractions gave 37-pixel text on a large
        view and 12-pixel text side by side). Runs at the start of every render, resizes included."""
        box = self._legend_box
        n = box.GetNumberOfEntries()
        width_px, height_px = self.plotter.renderer.GetSize()
        if not n or width_px < 2 or height_px < 2:
            return
        entries_px = min(LEGEND_ENTRY_PX * n, 0.6 * height_px)
        box_width_px = min(LEGEND_ENTRY_PX * (1.5 + 0.55 * self._legend_chars), 0.45 * width_px)
        height, width = entries_px / height_px, box_width_px / width_px
        box.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        box.GetPositionCoordinate().SetValue(8 / width_px, 1 - 8 / height_px - height)
        box.GetPosition2Coordinate().SetCoordinateSystemToNormalizedViewport()
        box.GetPosition2Coordinate().SetValue(width, height)

    def legend_entries(self) -> list[str]:
        """The legend's label names as shown (empty when there is no legend)."""
        box = self._legend_box
        if not box.GetVisibility():
            return []
        return [box.GetEntryString(i) for i in range(box.GetNumberOfEntries())]

    def shown_colours(self) -> np.ndarray | None:
        """(F, 3) uint8 colours of the current categorical quantity, as drawn."""
        if self.quantity is None or self.quantity.kind != CATEGORICAL:
            return None
        return np.asarray(self.poly.cell_data[self._array_for(self.quantity)])

    # -- display options -------------------------------------------------------------------
    def set_edges(self, on: bool) -> None:
        self._edges = bool(on)
        if self.actor is not None:
            self.actor.GetProperty().SetEdgeVisibility(self._edges)
            self.request_render()

    def edges_shown(self) -> bool:
        return self._edges

    def set_wireframe(self, on: bool) -> None:
        """Draw the mesh's edges only (VTK's wireframe representation), or its surface."""
        self._wireframe = bool(on)
        if self.actor is not None:
            prop = self.actor.GetProperty()
            prop.SetRepresentationToWireframe() if on else prop.SetRepresentationToSurface()
            self.request_render()

    def reset_camera(self) -> None:
        """A front view: up along the mesh's longest extent, looking along its thinnest, fitted to the view
        (to the narrowest of the linked views, so the mesh fits in each)."""
        if self.poly is not None:
            lo, hi = np.asarray(self.poly.bounds).reshape(3, 2).T
            extent = hi - lo
            order = np.argsort(extent)
            view, up = np.zeros(3), np.zeros(3)
            view[order[0]] = 1.0
            up[order[2]] = 1.0
            self.plotter.view_vector(view + 0.35 * np.eye(3)[order[1]], viewup=up, render=False)
        views = [self] + [v for v in self._partners if v.isVisible()]
        narrowest = min(views, key=lambda v: v.plotter.interactor.width() / max(v.plotter.interactor.height(), 1))
        narrowest.plotter.renderer.ResetCamera()
        self.plotter.renderer.ResetCameraClippingRange()
        self.request_render()
        self._sync_partners()

    def link_camera(self, other: Viewport) -> None:
        """Share one camera with ``other``: moving either view moves both."""
        other.plotter.renderer.SetActiveCamera(self.plotter.renderer.GetActiveCamera())
        if other not in self._partners:
            self._partners.append(other)
        if self not in other._partners:
            other._partners.append(self)

    def _sync_partners(self, *_):
        for other in self._partners:
            if other.isVisible():
                other.request_render()

    def request_render(self) -> None:
        """Render once at the next turn of the event loop, however many changes asked for it."""
        self._render_timer.start()

    def _render_now(self) -> None:
        if not getattr(self.plotter, "_closed", False):
            self.plotter._render_now()

    def render(self) -> None:
        """Render now (screenshots, tests)."""
        self._render_timer.stop()
        self._render_now()

    def set_title(self, title: str) -> None:
        self._title.setText(title)
        self._title.setVisible(bool(title))

    # -- picking ---------------------------------------------------------------------------
    def pick_display(self, x: int, y: int) -> int:
        """The face under display position (x, y) (VTK pixels, origin bottom left), or -1."""
        if self.actor is None:
            return -1
        if not self._picker.Pick(x, y, 0, self.plotter.renderer):
            return -1
        return int(self._picker.GetCellId())

    def face_display_position(self, face: int) -> tuple[int, int]:
        """Display position (VTK pixels, origin bottom left) of a face's centroid: for tests and tools."""
        renderer = self.plotter.renderer
        centroid = self.poly.points[self.poly.regular_faces[face]].mean(axis=0)
        renderer.SetWorldPoint(*centroid, 1.0)
        renderer.WorldToDisplay()
        x, y, _ = renderer.GetDisplayPoint()
        return int(round(x)), int(round(y))

    def _event_position(self) -> tuple[int, int]:
        return tuple(self.plotter.iren.interactor.GetEventPosition())

    def _on_press(self, _obj, _event):
        self._press_at = self._event_position()

    def _on_release(self, _obj, _event):
        if self._press_at is None:
            return
        x0, y0 = self._press_at
        x, y = self._event_position()
        self._press_at = None
        if abs(x - x0) <= CLICK_TOLERANCE_PX and abs(y - y0) <= CLICK_TOLERANCE_PX:
            face = self.pick_display(x, y)
            if face >= 0:
                self.facePicked.emit(face)

    def highlight_face(self, face: int) -> None:
        """Outline ``face`` (-1: none)."""
        if self._highlight is not None:
            self.plotter.remove_actor(self._highlight, render=False)
            self.plotter.remove_actor(self._marker, render=False)
            self._highlight = self._marker = None
        if face >= 0 and self.poly is not None:
            corners = np.asarray(self.poly.points[self.poly.regular_faces[face]], dtype=np.float64)
            normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
            normal /= max(np.linalg.norm(normal), 1e-300)
            corners = corners + normal * 1e-3 * self.poly.length  # lift the outline off the surface
            outline = pv.PolyData(corners, lines=np.array([4, 0, 1, 2, 0]))
            self._highlight = self.plotter.add_mesh(outline, color="#ff2d55", line_width=4, pickable=False,
                                                    render_lines_as_tubes=False, reset_camera=False, name="picked",
                                                    render=False)
            # a dot at the centroid: a small triangle's outline alone is hard to find on a large mesh
            self._marker = self.plotter.add_mesh(pv.PolyData(corners.mean(axis=0, keepdims=True)), color="white",
                                                 point_size=11, render_points_as_spheres=True, pickable=False,
                                                 reset_camera=False, name="picked_marker", render=False)
        self.request_render()

    def screenshot(self) -> np.ndarray:
        """(H, W, 3) uint8 of the view as rendered."""
        self.render()
        return np.asarray(self.plotter.screenshot(return_img=True))

    def close_view(self) -> None:
        self.plotter.close()
