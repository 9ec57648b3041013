"""The 3D view: one `QtInteractor` showing one PolyData per mesh, coloured by the current quantity.

The PolyData is built once per mesh, its cells in `Mesh.faces` order (cell id = face index). A quantity
becomes one cell array the first time it is shown; switching only points the mapper at another array,
so it is instant. Categorical quantities are stored as RGB colours (from `sfcn_core.labels.palette`) with
a legend of label names; scalar ones as floats through a lookup table (the colormap and range of their
`app.colouring.Colouring`) with a scalar bar of values.

A mesh of more than `proxy.PROXY_MIN_FACES` faces is not drawn on the GUI thread (with software OpenGL one
frame of it would freeze the window): the view draws its light proxy (`app.proxy`) while the camera moves or
the picture is out of date, and a worker (`app.still`) draws the full mesh off the thread once the view has
rested for STILL_DELAY_MS; its picture is then shown behind the overlays. Picking, the legend and every
array stay the full mesh's. Exceptions: screenshots (`full_detail`), the edit mode on a mesh of at most
PAINT_DIRECT_FACES faces whose frames here take at most PAINT_FRAME_MS (the brush's strokes at full detail as
they are painted), and a machine where the worker cannot get an off-screen EGL context (its `failed` signal:
every mesh is then drawn here).
"""
from __future__ import annotations

import contextlib
import time

import numpy as np
import pyvista as pv
from PySide6 import QtCore, QtWidgets
from pyvistaqt import QtInteractor
from vtkmodules.vtkRenderingAnnotation import vtkLegendBoxActor, vtkScalarBarActor

from sfcn_core.labels import UNLABELLED_COLOUR, palette, strip_category  # the files' colours, grey for -1

from .colouring import Colouring, colour_range
from .document import CATEGORICAL, Quantity
from .picking import FaceLocator, display_ray
from .proxy import PROXY_MIN_FACES, Proxy
from .still import Scene, StillRenderer

SURFACE_COLOUR = (0.82, 0.82, 0.80)
BACKGROUNDS = {"dark": ("#3a3f4b", "#1c1e24"), "white": ("white", None), "black": ("black", None)}
BACKGROUND = BACKGROUNDS["dark"]
# the scene's lights: pyvista's light kit (the default), one light at the camera (no side is dark), or no
# shading at all (each face exactly in its quantity's colour, as the legend shows it)
LIGHTINGS = ("kit", "headlight", "none")
# direction from the mesh to the camera, and the view's up
VIEW_PRESETS = {"+x": ((1, 0, 0), (0, 1, 0)), "-x": ((-1, 0, 0), (0, 1, 0)), "+y": ((0, 1, 0), (0, 0, -1)),
                "-y": ((0, -1, 0), (0, 0, 1)), "+z": ((0, 0, 1), (0, 1, 0)), "-z": ((0, 0, -1), (0, 1, 0)),
                "iso": ((1, 1, 1), (0, 1, 0))}
CLICK_TOLERANCE_PX = 4
LEGEND_ENTRY_PX = 22  # height of one legend entry in logical pixels: text about as large as the panel's
LEGEND_MIN_ENTRY_PX = 12  # the smallest it shrinks to, in a small view, before it may cover the mesh
LEGEND_MARGIN_PX = 8
LEGEND_HIDDEN_COLOUR = (0.45, 0.45, 0.45)  # a hidden label's legend entry while another is shown alone
MARKER_POINT_PX = 11  # the picked face's centroid dot
MARKER_LINE_PX = 4  # the picked face's outline
SCALAR_BAR_WIDTH_PX = 90
STILL_DELAY_MS = 150  # the view rests this long before the full mesh is drawn off the GUI thread
# in edit mode a mesh up to this size is drawn on the GUI thread: the brush's strokes show at full detail
# as they are painted (a proxy's cells are coarser than the brush). Each frame then costs the full mesh's
# render under software GL; at 300k faces about 200 ms (bench_viewer_stalls.py --edit-renders, BENCHMARKS.md),
# so bigger meshes paint on the proxy
PAINT_DIRECT_FACES = 60_000
# ... and only while a frame of it takes at most this long (the worker's last drawing of it when an edit
# session starts, then two frames here in a row): with software GL the window's composition and the dab add
# 60-65 ms to each, and a painting stroke should never freeze the window for 100 ms (BENCHMARKS.md, "Viewer
# stalls: progress repaints and messages"); a GPU draws it in a few ms
PAINT_FRAME_MS = 30.0


MESH_SAMPLE_POINTS = 4096  # vertices projected to find where the mesh is on screen


def _covered(rect, points: np.ndarray | None) -> int:
    """How many of ``points`` (N, 2) lie in rectangle (x0, y0, x1, y1)."""
    if points is None:
        return 0
    x0, y0, x1, y1 = rect
    return int(np.count_nonzero((points[:, 0] >= x0) & (points[:, 0] <= x1)
                                & (points[:, 1] >= y0) & (points[:, 1] <= y1)))


def legend_layout(view_px: tuple[float, float], n: int, chars: int, ratio: float,
                  mesh_points: np.ndarray | None) -> tuple[float, float, float, float]:
    """(x0, y0, width, height) in device pixels (origin bottom left) of a legend of ``n`` entries whose
    longest name has ``chars`` characters, in a view of ``view_px`` (width, height) device pixels where one
    logical pixel is ``ratio`` device pixels. Entries LEGEND_ENTRY_PX tall (logical) in the top-left corner
    where that covers none of ``mesh_points`` (N, 2) (the mesh's vertices on screen); else the first other
    corner that covers none (top right, bottom right, bottom left: the orientation axes sit there),
    shrinking to LEGEND_MIN_ENTRY_PX until one does; where none does, the corner that covers fewest."""
    width_px, height_px = view_px
    margin = LEGEND_MARGIN_PX * ratio
    best = None
    sizes = np.linspace(LEGEND_ENTRY_PX, LEGEND_MIN_ENTRY_PX, 6) * ratio
    for entry in sizes:
        h = min(entry * n, 0.6 * height_px)
        w = min(entry * (1.5 + 0.55 * chars), 0.45 * width_px)
        corners = ((margin, height_px - margin - h), (width_px - margin - w, height_px - margin - h),
                   (width_px - margin - w, margin), (margin, margin))
        for x0, y0 in corners:
            covered = _covered((x0, y0, x0 + w, y0 + h), mesh_points)
            if covered == 0:
                return x0, y0, w, h
            if entry == sizes[-1] and (best is None or covered < best[0]):
                best = (covered, (x0, y0, w, h))
    return best[1]


def quantity_colours(q: Quantity) -> np.ndarray:
    """(L, 3) uint8 colours of a categorical quantity's label ids."""
    n = max(len(q.label_names), int(q.values.max()) + 1 if q.values.size else 0, 1)
    colours = q.colours if q.colours is not None else palette(n)
    if colours.shape[0] < n:
        colours = np.concatenate([colours, palette(n)[colours.shape[0]:]])
    return colours


def label_rgb(values: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """(F, 3) uint8 colours of label ids ``values`` (F,) from ``colours`` (L, 3) uint8 (L above the largest
    id), UNLABELLED_COLOUR for -1: one take from the table with the unlabelled colour appended."""
    table = np.vstack([np.asarray(colours, dtype=np.uint8), np.asarray(UNLABELLED_COLOUR, np.uint8)[None]])
    return np.take(table, np.where(values >= 0, values, len(table) - 1), axis=0)  # take: ~10x faster than []


def present_labels(values: np.ndarray) -> np.ndarray:
    """The sorted label ids >= 0 that occur in ``values`` (F,) (a count, not a sort: linear in F)."""
    if values.size == 0:
        return np.zeros(0, np.int64)
    return np.flatnonzero(np.bincount(values + 1)[1:])


def vertex_normals(poly: pv.PolyData) -> np.ndarray:
    """(V, 3) float32 unit vertex normals: the sum of the adjacent triangles' area-weighted normals (the
    cross products), for smooth shading; 0 on vertices in no triangle."""
    points = np.asarray(poly.points, dtype=np.float64)
    faces = np.asarray(poly.regular_faces)
    cross = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    corners = faces.ravel()
    normals = np.stack([np.bincount(corners, weights=np.repeat(cross[:, k], 3), minlength=len(points))
                        for k in range(3)], axis=1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return (normals / np.where(length > 0, length, 1.0)).astype(np.float32)


def make_polydata(mesh) -> pv.PolyData:
    """The PolyData of a mesh, cells in `Mesh.faces` order (no GL: may be built on a worker thread)."""
    return pv.PolyData.from_regular_faces(mesh.vertices, mesh.faces)


class Viewport(QtWidgets.QWidget):
    """A 3D view of the document's mesh. Emits `facePicked(face)` on a click (not a drag) on the surface,
    `facePicked(-1)` on a click on empty space; a click on a legend entry shows that label alone (again: all)."""

    facePicked = QtCore.Signal(int)  # -1: a click on empty space (deselect)
    isolationChanged = QtCore.Signal(object)  # the label id shown alone, or None
    filesDropped = QtCore.Signal(list)  # local paths dropped on the view, for the window to open
    # the edit mode's brush (`set_painting`): the face and world point (3,) under the cursor as the left
    # button goes down and while it is dragged (face -1: off the surface), then the release
    paintPressed = QtCore.Signal(int, object)
    paintMoved = QtCore.Signal(int, object)
    paintReleased = QtCore.Signal()

    previewReady = QtCore.Signal(object)  # a `Proxy` of a mesh still loading (any thread may emit it)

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
        self._smooth = False
        self._backface: str | None = None
        self._background = "dark"
        self._lighting = "kit"
        self._axes = False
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
        self._lut_cmap = "viridis"
        self.colouring: Colouring | None = None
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
        self.capture_scale = 1  # a screenshot's resolution multiplier while it is taken (`app.capture`)
        self.plotter.renderer.AddObserver("StartEvent", self._before_render)
        # a whole frame's time, as painting waits for it (`_after_render`)
        self.plotter.render_window.AddObserver("StartEvent", self._frame_started)
        self.plotter.render_window.AddObserver("EndEvent", self._after_render)
        # drawing big meshes off the GUI thread (`app.still`): the proxy, the worker and its latest picture
        self.proxy: Proxy | None = None
        self._proxy_actor = None
        self._preview_actor = None  # the proxy of a mesh still loading, shown alone
        self._deferred = False  # the mesh is drawn by the worker, the proxy stands in on the GUI thread
        self._full_detail = 0  # > 0: the GUI thread draws the full mesh (screenshots)
        self._still: StillRenderer | None = None
        self._still_ok = True
        self._geometry_id = 0
        self._geometry = None  # (points (V, 3), faces (F, 3)) of the deferred mesh, for the worker
        self._requested = None  # the token of the latest picture asked for
        self._picture = None  # (token, vtkTexture) of the latest picture received
        self._proxy_key = None  # the colouring the proxy was last given
        self._sent_colours = None  # (array name, its MTime) last sent to the worker
        self.drawn: str = ""  # what the latest GUI render drew: "mesh", "proxy", "picture" or "preview"
        self._still_timer = QtCore.QTimer(self)
        self._still_timer.setSingleShot(True)
        self._still_timer.setInterval(STILL_DELAY_MS)
        self._still_timer.timeout.connect(self._request_still)
        self.previewReady.connect(self.show_preview, QtCore.Qt.QueuedConnection)
        # a square centred on the origin inside unused corner points at +-0.5: the legend scales the symbol by
        # its bounds, so the margin keeps the square off the text
        square = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
        self._legend_symbol = pv.PolyData(np.vstack([0.35 * square, 0.5 * square]), faces=np.array([4, 0, 1, 2, 3]))
        self._render_timer = QtCore.QTimer(self)
        self._render_timer.setSingleShot(True)
        self._render_timer.setInterval(0)
        self._render_timer.timeout.connect(self._render_now)
        self._locator: FaceLocator | None = None  # built on the first pick of a mesh, then kept
        self._legend_ids: list[int] = []  # the label id of each legend entry, top to bottom
        self._legend_colours: list[tuple] = []  # and its colour (0..1)
        self.isolated: int | None = None  # the label id shown alone (legend click), or None
        self._isolated_array: str | None = None
        self._press_at = None
        self._painting = False  # the edit mode: the left button paints instead of turning the camera
        self._paint_direct = True  # False once frames of this mesh drawn here while painting were too slow
        self._paint_frames_ms: list[float] = []  # the full mesh's last two render times here in this edit session
        self._render_started = 0.0
        self._paint_down = False
        # right-drag pans (as in Polyscope and MeshLab); the wheel and shift/ctrl + right-drag zoom
        self.plotter.enable_custom_trackball_style(right="pan", shift_right="dolly", control_right="dolly")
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
        self._paint_frames_ms = []  # two frames in a row of this session decide (`_after_render`) ...
        if on and self._still is not None and self._still.drawn and 1000 * self._still.seconds > PAINT_FRAME_MS:
            self._paint_direct = False  # ... unless the worker's last drawing of the mesh already took longer
        self.request_render()  # a big mesh is drawn here while painting (PAINT_DIRECT_FACES), else not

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
    def set_mesh(self, mesh, poly: pv.PolyData | None = None, proxy: Proxy | None = None) -> None:
        """Build (or share) the PolyData of ``mesh``; the camera is reset. ``proxy`` (`app.proxy`, built
        with the PolyData off the GUI thread): a big mesh's stand-in; without one a big mesh is drawn on the
        GUI thread."""
        self.plotter.clear_actors()
        self._legend_box.VisibilityOff()
        self._highlight = self._marker = None
        self._preview_actor = self._proxy_actor = None
        self._arrays = {}
        self.quantity = None
        self.poly = poly if poly is not None else make_polydata(mesh)
        self.actor = self.plotter.add_mesh(
            self.poly, color=SURFACE_COLOUR, show_edges=self._edges, edge_color="#303030", line_width=0.5,
            lighting=True, pickable=True, reset_camera=False, name="mesh", render=False,
        )
        self._set_deferred(mesh, proxy)
        if self._wireframe:
            self.actor.GetProperty().SetRepresentationToWireframe()
        self.set_smooth_shading(self._smooth)
        self.set_backface_colour(self._backface)
        self.actor.GetProperty().SetLighting(self._lighting != "none")
        mapper = self.actor.GetMapper()
        mapper.SetScalarModeToUseCellFieldData()
        mapper.ScalarVisibilityOff()
        self._locator = None
        self._paint_direct, self._paint_frames_ms = True, []
        self.isolated = None
        self._isolated_array = None
        self._scalar_bar.VisibilityOff()
        for prop in (self._scalar_bar, self._legend_box):  # clearing may have taken them
            if not self.plotter.renderer.HasViewProp(prop):
                self.plotter.renderer.AddViewProp(prop)
        self.reset_camera()

    def _set_deferred(self, mesh, proxy: Proxy | None) -> None:
        """Draw the mesh off the GUI thread when it is big, a proxy is given and the worker can draw."""
        self._geometry_id += 1
        self._requested = self._picture = self._proxy_key = self._sent_colours = None
        self._still_timer.stop()
        self.plotter.renderer.TexturedBackgroundOff()
        self._deferred = bool(proxy is not None and self._still_ok and mesh.n_faces > PROXY_MIN_FACES)
        self.proxy = proxy if self._deferred else None
        if not self._deferred:
            self._geometry = None
            return
        self._geometry = (np.asarray(self.poly.points), np.asarray(mesh.faces))
        self._proxy_actor = self.plotter.add_mesh(self.proxy.poly, color=SURFACE_COLOUR, lighting=True,
                                                  pickable=False, reset_camera=False, name="proxy", render=False)
        self._proxy_actor.SetProperty(self.actor.GetProperty())  # one surface look for both
        self.actor.VisibilityOff()
        if self._still is None:
            self._still = StillRenderer(self)
            self._still.imageReady.connect(self._on_still)
            self._still.failed.connect(self._on_still_failed)

    # -- drawing off the GUI thread -------------------------------------------------------
    def show_preview(self, proxy: Proxy) -> None:
        """Show ``proxy``, the stand-in of a mesh still loading, alone and fitted to the view; picking is off
        until `set_mesh` (or `end_preview`, when the load failed)."""
        self.end_preview()
        self._preview_actor = self.plotter.add_mesh(proxy.poly, color=SURFACE_COLOUR, lighting=True,
                                                    pickable=False, reset_camera=False, name="preview",
                                                    render=False)
        for prop in (self.actor, self._proxy_actor, self._highlight, self._marker):
            if prop is not None:
                prop.VisibilityOff()
        self._legend_box.VisibilityOff()
        self._scalar_bar.VisibilityOff()
        self.plotter.renderer.TexturedBackgroundOff()
        self.plotter.renderer.ResetCamera()
        # drawn now, not at the next turn of the event loop: the mesh's own arrival may be queued behind
        # this call and would replace the preview before it was ever seen (a small mesh, cheap to draw)
        self.render()

    def previewing(self) -> bool:
        return self._preview_actor is not None

    def end_preview(self) -> None:
        """Drop a preview and show the open mesh again (its load failed)."""
        if self._preview_actor is None:
            return
        self.plotter.remove_actor(self._preview_actor, render=False)
        self._preview_actor = None
        if self.actor is not None:
            self.actor.SetVisibility(not self._deferred)
        for prop in (self._highlight, self._marker):
            if prop is not None:
                prop.VisibilityOn()
        if self.quantity is not None:
            self.show_quantity(self.quantity, self.colouring)
        self._picture = None
        self.reset_camera()

    @contextlib.contextmanager
    def full_detail(self):
        """A context in which the GUI thread draws the full mesh itself (screenshots at any size)."""
        self._full_detail += 1
        try:
            yield
        finally:
            self._full_detail -= 1
            if self._deferred and not self._full_detail:
                self.actor.VisibilityOff()

    def showing_full(self) -> bool:
        """The view shows the full mesh as it is now: drawn here, or the worker's up-to-date picture."""
        if not self._deferred or self.drawn == "mesh":
            return self.drawn == "mesh"
        return self.drawn == "picture" and self._picture is not None and self._picture[0] == self._token()

    def _token(self):
        """What a picture of the deferred mesh depends on: the colours and their mapping, the surface's
        look, the camera, the view's size and background."""
        mapper = self.actor.GetMapper()
        name = mapper.GetArrayName() if mapper.GetScalarVisibility() else None
        array = self.poly.GetCellData().GetArray(name) if name else None
        lut = mapper.GetLookupTable() if name else None
        renderer = self.plotter.renderer
        camera = renderer.GetActiveCamera()
        back = self.actor.GetBackfaceProperty()
        colour = (name, array.GetMTime() if array is not None else 0, mapper.GetMTime(),
                  lut.GetMTime() if lut is not None else 0)
        look = (self.actor.GetProperty().GetMTime(), back.GetMTime() if back is not None else 0,
                bool(self.actor.GetForceOpaque()), "Normals" in self.poly.point_data)
        view = (camera.GetPosition(), camera.GetFocalPoint(), camera.GetViewUp(), camera.GetViewAngle(),
                camera.GetParallelProjection(), camera.GetParallelScale(), tuple(renderer.GetSize()),
                renderer.GetBackground(), renderer.GetBackground2(), renderer.GetGradientBackground())
        return self._geometry_id, colour, look, view

    def _paints_full_mesh(self) -> bool:
        """Whether a deferred mesh is drawn here while painting: up to `PAINT_DIRECT_FACES` faces, while a
        frame of it stays within `PAINT_FRAME_MS` (the worker's last drawing when the edit session starts,
        then `_after_render`'s frames here)."""
        return self._painting and self._paint_direct and self.poly.n_cells <= PAINT_DIRECT_FACES

    def _frame_started(self, *args) -> None:
        self._render_started = time.perf_counter()

    def _after_render(self, *args) -> None:
        if not (self._deferred and self.drawn == "mesh" and self._painting and not self._full_detail):
            return
        self._paint_frames_ms = [*self._paint_frames_ms[-1:], 1000.0 * (time.perf_counter() - self._render_started)]
        if len(self._paint_frames_ms) == 2 and min(self._paint_frames_ms) > PAINT_FRAME_MS:
            self._paint_direct = False  # for this mesh: the proxy stands in while painting from the next frame
            self.request_render()

    def _before_render(self, *args) -> None:
        """At the start of every render of the view: what to draw of a deferred mesh (its picture when it is
        up to date, else the proxy coloured as the mesh is, and a picture asked for once the view rests),
        then the legend's place."""
        if self._deferred and self.actor is not None and self._preview_actor is None:
            renderer = self.plotter.renderer
            if self._full_detail or self._paints_full_mesh():
                self.actor.VisibilityOn()
                self._proxy_actor.VisibilityOff()
                renderer.TexturedBackgroundOff()
                self.drawn = "mesh"
            else:
                token = self._token()
                self.actor.VisibilityOff()
                if self._picture is not None and self._picture[0] == token:
                    self._proxy_actor.VisibilityOff()
                    renderer.SetBackgroundTexture(self._picture[1])
                    renderer.TexturedBackgroundOn()
                    self.drawn = "picture"
                else:
                    renderer.TexturedBackgroundOff()
                    self._sync_proxy(token[1])
                    self._proxy_actor.VisibilityOn()
                    self.drawn = "proxy"
                    if token != self._requested:
                        self._still_timer.start()
        elif self._preview_actor is not None:
            self.drawn = "preview"
        else:
            self.drawn = "mesh" if self.actor is not None else ""
        self._place_legend()

    def _sync_proxy(self, colour_key) -> None:
        """Give the proxy the full mesh's colours (one take of the shown cell array), mapping and look."""
        actor = self._proxy_actor
        actor.SetBackfaceProperty(self.actor.GetBackfaceProperty())
        actor.SetForceOpaque(self.actor.GetForceOpaque())
        if self._smooth and "Normals" not in self.proxy.poly.point_data:
            self.proxy.poly.point_data["Normals"] = vertex_normals(self.proxy.poly)
            self.proxy.poly.GetPointData().SetActiveNormals("Normals")
        if colour_key == self._proxy_key:
            return
        self._proxy_key = colour_key
        full, mapper = self.actor.GetMapper(), actor.GetMapper()
        name = colour_key[0]
        if name is None:
            mapper.ScalarVisibilityOff()
            return
        self.proxy.poly.cell_data[name] = np.take(np.asarray(self.poly.cell_data[name]), self.proxy.source_face, axis=0)
        mapper.SetScalarModeToUseCellFieldData()
        mapper.SelectColorArray(name)
        mapper.SetColorMode(full.GetColorMode())
        mapper.SetLookupTable(full.GetLookupTable())
        mapper.SetScalarRange(full.GetScalarRange())
        mapper.SetUseLookupTableScalarRange(False)
        mapper.ScalarVisibilityOn()

    def _scene(self) -> Scene:
        """A snapshot of what the worker draws (copies: the GUI thread may change the originals)."""
        from vtkmodules.vtkCommonCore import vtkLookupTable
        from vtkmodules.vtkRenderingCore import vtkCamera, vtkLight, vtkProperty

        renderer, mapper = self.plotter.renderer, self.actor.GetMapper()
        name = mapper.GetArrayName() if mapper.GetScalarVisibility() else None
        colours = None
        if name:
            array = self.poly.GetCellData().GetArray(name)
            key = (name, array.GetMTime())
            if key != self._sent_colours:
                colours = (name, np.array(self.poly.cell_data[name], copy=True))
                self._sent_colours = key
        lut = None
        if name and mapper.GetLookupTable() is not None:
            lut = vtkLookupTable()
            lut.DeepCopy(mapper.GetLookupTable())
        prop = vtkProperty()
        prop.DeepCopy(self.actor.GetProperty())
        back = None
        if self.actor.GetBackfaceProperty() is not None:
            back = vtkProperty()
            back.DeepCopy(self.actor.GetBackfaceProperty())
        camera = vtkCamera()
        camera.DeepCopy(renderer.GetActiveCamera())
        lights = []
        for light in renderer.GetLights():
            copy = vtkLight()
            copy.DeepCopy(light)
            lights.append(copy)
        normals = np.asarray(self.poly.point_data["Normals"]) if "Normals" in self.poly.point_data else None
        top = renderer.GetBackground2() if renderer.GetGradientBackground() else None
        return Scene(geometry_id=self._geometry_id, geometry=self._geometry, normals=normals, colour_id=name,
                     colours=colours, colour_mode=mapper.GetColorMode(), lut=lut,
                     scalar_range=tuple(mapper.GetScalarRange()), prop=prop, backface=back,
                     force_opaque=bool(self.actor.GetForceOpaque()), camera=camera, lights=lights,
                     size=tuple(renderer.GetSize()), background=(renderer.GetBackground(), top))

    def _request_still(self) -> None:
        if not self._deferred or self._preview_actor is not None or getattr(self.plotter, "_closed", False):
            return
        token = self._token()
        if token == self._requested or (self._picture is not None and self._picture[0] == token):
            return
        self._requested = token
        self._still.request(token, self._scene())

    def _on_still(self, token, image) -> None:
        """The worker's picture: shown when it still describes the view (else a newer one is on its way)."""
        from vtkmodules.vtkRenderingCore import vtkTexture

        if not self._deferred or token[0] != self._geometry_id:
            return
        texture = vtkTexture()
        texture.SetInputData(image)
        texture.InterpolateOff()
        self._picture = (token, texture)
        if token == self._token():
            self._render_timer.start()

    def _on_still_failed(self, message: str) -> None:
        """No off-screen drawing here: draw big meshes on the GUI thread as before."""
        import sys

        print(f"sfcn-viewer: big meshes are drawn on the GUI thread ({message})", file=sys.stderr)
        self._still_ok = False
        if self._deferred:
            self._deferred = False
            self.actor.VisibilityOn()
            self._proxy_actor.VisibilityOff()
            self.request_render()

    def still_renderer(self) -> StillRenderer | None:
        return self._still

    # -- quantities ------------------------------------------------------------------------
    def _array_for(self, q: Quantity) -> str:
        name = f"q:{q.name}"
        made_of = self._arrays.get(name)
        if made_of is None or made_of[0] is not q.values or made_of[1] is not q.colours:
            if q.kind == CATEGORICAL:
                self.poly.cell_data[name] = label_rgb(q.values, quantity_colours(q))
            else:
                self.poly.cell_data[name] = np.ascontiguousarray(q.values, dtype=np.float32)
            self._arrays[name] = (q.values, q.colours)
        return name

    def show_quantity(self, q: Quantity | None, colouring: Colouring | None = None) -> None:
        """Colour the surface by ``q`` (None: plain surface); a scalar one by ``colouring`` (its colormap and
        range, `app.colouring`; None: the quantity's own map over its full range)."""
        if self.actor is None:
            return
        mapper = self.actor.GetMapper()
        keep = self.isolated if (q is not None and self.quantity is not None and q.name == self.quantity.name
                                 and q.kind == CATEGORICAL and np.any(q.values == self.isolated)) else None
        if self.isolated is not None:
            self.isolate_label(None)
        self.quantity = q
        self.colouring = colouring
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
            present = present_labels(q.values)
            entries = [(strip_category(q.label_names[i]) if i < len(q.label_names) else f"label {i}",
                        colours[i] / 255.0) for i in present]
            self._legend_ids = [int(i) for i in present]
            self._legend_colours = [tuple(float(c) for c in colour) for _, colour in entries]
            self._set_legend(entries)
        else:
            mapper.SelectColorArray(self._array_for(q))
            mapper.SetColorModeToMapScalars()
            colouring = colouring or Colouring(cmap=q.cmap)
            if self._lut_cmap != colouring.cmap:
                self._lut = pv.LookupTable(colouring.cmap)
                self._lut_cmap = colouring.cmap
            mapper.SetLookupTable(self._lut)
            lo, hi = colour_range(q.values, colouring, q.colour_range())
            mapper.SetScalarRange(lo, hi)
            mapper.SetUseLookupTableScalarRange(False)
            mapper.ScalarVisibilityOn()
            self._lut.SetRange(lo, hi)
            self._scalar_bar.SetLookupTable(self._lut)
            self._scalar_bar.SetTitle(q.name)
            self._scalar_bar.VisibilityOn()
        if keep is not None:
            self.isolate_label(keep)
        self.request_render()

    def _set_legend(self, entries) -> None:
        box = self._legend_box
        box.SetNumberOfEntries(len(entries))
        for i, (text, colour) in enumerate(entries):
            box.SetEntry(i, self._legend_symbol, str(text), tuple(float(c) for c in colour))
        self._legend_chars = max((len(str(text)) for text, _ in entries), default=0)
        self._place_legend()
        box.SetVisibility(bool(entries))

    def pixel_ratio(self) -> float:
        """Device pixels per logical pixel of the view (2 at 200% scaling), times a screenshot's
        resolution multiplier while one is taken: the legend, scalar bar and pick marker are sized by it."""
        return float(self.devicePixelRatioF()) * self.capture_scale

    def mesh_screen_points(self) -> np.ndarray | None:
        """(N, 2) display pixels (origin bottom left) of up to MESH_SAMPLE_POINTS of the mesh's vertices
        (every k-th) in front of the camera, or None: one matrix product with the camera's projection."""
        if self.poly is None or self.poly.n_points == 0:
            return None
        renderer = self.plotter.renderer
        width_px, height_px = renderer.GetSize()
        step = max(1, self.poly.n_points // MESH_SAMPLE_POINTS)
        points = np.asarray(self.poly.points)[::step]
        matrix = renderer.GetActiveCamera().GetCompositeProjectionTransformMatrix(
            width_px / max(height_px, 1), -1.0, 1.0)
        m = np.array([[matrix.GetElement(i, j) for j in range(4)] for i in range(4)])
        clip = points @ m[:3, :3].T + m[:3, 3]
        w = points @ m[3, :3] + m[3, 3]
        front = w > 0
        ndc = clip[front, :2] / w[front, None]
        return np.column_stack([(ndc[:, 0] + 1) * 0.5 * width_px, (ndc[:, 1] + 1) * 0.5 * height_px])

    def _place_legend(self, *_) -> None:
        """Size the legend in device pixels (`legend_layout`: LEGEND_ENTRY_PX logical pixels an entry, so the
        same on a 200% screen) and put it where it leaves the mesh free, whatever the view's size (the box
        scales its text to fit). Runs at the start of every render, resizes and camera moves included."""
        box = self._legend_box
        ratio = self.pixel_ratio()
        self._scalar_bar.SetMaximumWidthInPixels(int(round(SCALAR_BAR_WIDTH_PX * ratio)))
        if self._marker is not None:  # a screenshot's multiplier changes the ratio after it was made
            self._highlight.GetProperty().SetLineWidth(MARKER_LINE_PX * ratio)
            self._marker.GetProperty().SetPointSize(MARKER_POINT_PX * ratio)
        n = box.GetNumberOfEntries()
        width_px, height_px = self.plotter.renderer.GetSize()
        if not n or width_px < 2 or height_px < 2:
            return
        x0, y0, w, h = legend_layout((width_px, height_px), n, self._legend_chars, ratio, self.mesh_screen_points())
        box.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        box.GetPositionCoordinate().SetValue(x0 / width_px, y0 / height_px)
        box.GetPosition2Coordinate().SetCoordinateSystemToNormalizedViewport()
        box.GetPosition2Coordinate().SetValue(w / width_px, h / height_px)

    def legend_rect(self) -> tuple[float, float, float, float] | None:
        """(x0, y0, x1, y1) of the legend box in display pixels (origin bottom left), None when hidden."""
        box, renderer = self._legend_box, self.plotter.renderer
        if not box.GetVisibility() or not box.GetNumberOfEntries():
            return None
        x0, y0 = box.GetPositionCoordinate().GetComputedDisplayValue(renderer)
        x1, y1 = box.GetPosition2Coordinate().GetComputedDisplayValue(renderer)
        return float(x0), float(y0), float(x1), float(y1)

    def legend_entry_at(self, x: float, y: float) -> int:
        """The index of the legend entry at display position (x, y), or -1 (the entries share the box's
        height equally, the first at the top)."""
        rect = self.legend_rect()
        if rect is None:
            return -1
        x0, y0, x1, y1 = rect
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            return -1
        n = self._legend_box.GetNumberOfEntries()
        return int(min(n - 1, max(0, (y1 - y) // ((y1 - y0) / n))))

    def legend_entry_position(self, entry: int) -> tuple[int, int]:
        """Display position of the middle of legend entry ``entry`` (tests and tools click there)."""
        x0, y0, x1, y1 = self.legend_rect()
        height = (y1 - y0) / self._legend_box.GetNumberOfEntries()
        return int(round(x0 + 0.3 * (x1 - x0))), int(round(y1 - (entry + 0.5) * height))

    # -- isolating a label -----------------------------------------------------------------
    def isolate_label(self, label: int | None) -> None:
        """Show only the faces of label id ``label`` of the shown categorical quantity (None: all). The
        others get alpha 0 in an RGBA copy of the colours; the actor stays opaque, so the faces left are
        depth-sorted as usual and a transparent fragment is discarded."""
        q = self.quantity
        if label is not None and (q is None or q.kind != CATEGORICAL):
            label = None
        self.isolated = label
        mapper = self.actor.GetMapper() if self.actor is not None else None
        if self._isolated_array is not None and self.poly is not None:
            self.poly.cell_data.pop(self._isolated_array, None)
            self._isolated_array = None
        if mapper is not None and q is not None and q.kind == CATEGORICAL:
            name = self._array_for(q)
            if label is not None:
                rgba = np.empty((self.poly.n_cells, 4), np.uint8)
                rgba[:, :3] = self.poly.cell_data[name]
                rgba[:, 3] = np.where(q.values == label, 255, 0)
                name = f"{name}|only:{label}|{id(self)}"  # the dataset may be shared with another view
                self.poly.cell_data[name] = rgba
                self._isolated_array = name
            mapper.SelectColorArray(name)
            self.actor.SetForceOpaque(label is not None)
            for i, (entry_label, colour) in enumerate(zip(self._legend_ids, self._legend_colours)):
                shown = label is None or entry_label == label  # the hidden labels' entries greyed
                self._legend_box.SetEntryColor(i, colour if shown else LEGEND_HIDDEN_COLOUR)
        self.isolationChanged.emit(label)
        self.request_render()

    def hidden_faces(self) -> np.ndarray | None:
        """(F,) bool of the faces an isolated label hides, or None."""
        if self.isolated is None or self.quantity is None:
            return None
        return self.quantity.values != self.isolated

    def shown_alpha(self) -> np.ndarray:
        """(F,) uint8 opacity of each face as drawn (255 everywhere unless a label is isolated)."""
        if self._isolated_array is None:
            return np.full(self.poly.n_cells, 255, np.uint8)
        return np.asarray(self.poly.cell_data[self._isolated_array])[:, 3]

    def overlay_props(self) -> list:
        """The 2D props drawn over the mesh: the legend and the scalar bar (a screenshot may leave them out)."""
        return [self._legend_box, self._scalar_bar]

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

    def set_smooth_shading(self, on: bool) -> None:
        """Smooth (Phong over area-weighted vertex normals, computed once per mesh) or flat shading."""
        self._smooth = bool(on)
        if self.actor is None:
            return
        prop = self.actor.GetProperty()
        if on:
            if "Normals" not in self.poly.point_data:
                self.poly.point_data["Normals"] = vertex_normals(self.poly)
                self.poly.GetPointData().SetActiveNormals("Normals")
            prop.SetInterpolationToPhong()
        else:
            prop.SetInterpolationToFlat()  # VTK then ignores the point normals: one normal per triangle
        self.request_render()

    def smooth_shading(self) -> bool:
        return self._smooth

    def set_backface_colour(self, colour: str | None) -> None:
        """Draw the back of the triangles in ``colour`` (a Qt/VTK colour name or #rrggbb) on the plain
        surface (a quantity colours both sides), or as the front (None)."""
        self._backface = colour
        if self.actor is None:
            return
        if colour is None:
            self.actor.SetBackfaceProperty(None)
        else:
            back = self.actor.GetProperty().NewInstance()
            back.DeepCopy(self.actor.GetProperty())
            back.SetColor(pv.Color(colour).float_rgb)
            self.actor.SetBackfaceProperty(back)
        self.request_render()

    def set_background(self, kind: str) -> None:
        """``kind``: "dark" (the default gradient), "white" or "black"."""
        if kind not in BACKGROUNDS:
            raise ValueError(f"background must be one of {', '.join(BACKGROUNDS)}, got {kind!r}")
        self._background = kind
        bottom, top = BACKGROUNDS[kind]
        self.plotter.set_background(bottom, top=top)
        dark = kind != "white"
        for text in (self._scalar_bar.GetLabelTextProperty(), self._scalar_bar.GetTitleTextProperty()):
            text.SetColor(*((0.92, 0.92, 0.92) if dark else (0.1, 0.1, 0.1)))
        self.request_render()

    def set_lighting(self, kind: str) -> None:
        """``kind``: one of `LIGHTINGS`. The picked-face marker stays lit under "none"."""
        if kind not in LIGHTINGS:
            raise ValueError(f"lighting must be one of {', '.join(LIGHTINGS)}, got {kind!r}")
        self._lighting = kind
        self.plotter.remove_all_lights()
        if kind == "headlight":
            self.plotter.add_light(pv.Light(light_type="headlight"))
        else:
            self.plotter.enable_lightkit()
        if self.actor is not None:  # the proxy shares the surface's property
            self.actor.GetProperty().SetLighting(kind != "none")
        self.request_render()

    def lighting(self) -> str:
        return self._lighting

    def background(self) -> str:
        return self._background

    def set_parallel_projection(self, on: bool) -> None:
        """Orthographic (parallel) projection, or perspective; switching keeps the mesh's size on screen at
        the focal point (the parallel scale is the perspective view's half-height there)."""
        camera = self.plotter.renderer.GetActiveCamera()
        if bool(on) != bool(camera.GetParallelProjection()):
            if on:
                camera.SetParallelScale(camera.GetDistance() * np.tan(np.radians(camera.GetViewAngle()) / 2))
            camera.SetParallelProjection(bool(on))
            self.plotter.renderer.ResetCameraClippingRange()
        self.request_render()
        self._sync_partners()

    def view_preset(self, name: str) -> None:
        """Look along a preset direction (`VIEW_PRESETS`: "+x" looks from +X at the mesh, ... "iso"),
        fitted to the view."""
        if name not in VIEW_PRESETS:
            raise ValueError(f"view must be one of {', '.join(VIEW_PRESETS)}, got {name!r}")
        direction, up = VIEW_PRESETS[name]
        self.plotter.view_vector(direction, viewup=up, render=False)
        self.plotter.renderer.ResetCamera()
        self.plotter.renderer.ResetCameraClippingRange()
        self.request_render()
        self._sync_partners()

    def set_orientation_axes(self, on: bool) -> None:
        """The small X/Y/Z axes in the lower-left corner that turn with the camera."""
        self._axes = bool(on)
        if on:
            self.plotter.add_axes(interactive=False, line_width=2)
        elif getattr(self.plotter.renderer, "axes_widget", None) is not None:
            self.plotter.hide_axes()
        self.request_render()

    def orientation_axes(self) -> bool:
        return self._axes

    def recentre(self, x: int, y: int) -> bool:
        """Turn about the surface point under display position (x, y): the camera's focal point moves there
        and the camera with it (its direction and distance kept). False on empty space."""
        face, point = self.pick_point(x, y)
        if face < 0:
            return False
        camera = self.plotter.renderer.GetActiveCamera()
        shift = point - np.array(camera.GetFocalPoint())
        camera.SetFocalPoint(*point)
        camera.SetPosition(*(np.array(camera.GetPosition()) + shift))
        self.plotter.renderer.ResetCameraClippingRange()
        self.request_render()
        self._sync_partners()
        return True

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
        return self.pick_point(x, y)[0]

    def pick_point(self, x: int, y: int) -> tuple[int, np.ndarray | None]:
        """(face, world point (3,)) of the first drawn face under display position (x, y), or (-1, None):
        through a cell locator built once per mesh (`app.picking`) on the full mesh (whatever stands in for
        it on screen); faces hidden by an isolated label are passed through."""
        if self.actor is None or self.poly is None or self._preview_actor is not None:
            return -1, None
        if self._locator is None or self._locator.poly is not self.poly:
            self._locator = FaceLocator(self.poly)
        p0, p1 = display_ray(self.plotter.renderer, x, y)
        return self._locator.first_hit(p0, p1, self.hidden_faces())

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
        if self.plotter.iren.interactor.GetRepeatCount():  # the second press of a double click
            self._press_at = None
            self.recentre(*self._event_position())

    def _on_release(self, _obj, _event):
        if self._press_at is None:
            return
        x0, y0 = self._press_at
        x, y = self._event_position()
        self._press_at = None
        if abs(x - x0) <= CLICK_TOLERANCE_PX and abs(y - y0) <= CLICK_TOLERANCE_PX:
            entry = self.legend_entry_at(x, y)
            if entry >= 0:
                label = self._legend_ids[entry]
                self.isolate_label(None if self.isolated == label else label)
                return
            self.facePicked.emit(self.pick_display(x, y))  # -1 on empty space: deselect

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
            ratio = self.pixel_ratio()
            self._highlight = self.plotter.add_mesh(outline, color="#ff2d55", line_width=MARKER_LINE_PX * ratio,
                                                    pickable=False,
                                                    render_lines_as_tubes=False, reset_camera=False, name="picked",
                                                    render=False)
            # a dot at the centroid: a small triangle's outline alone is hard to find on a large mesh
            self._marker = self.plotter.add_mesh(pv.PolyData(corners.mean(axis=0, keepdims=True)), color="white",
                                                 point_size=MARKER_POINT_PX * ratio, render_points_as_spheres=True,
                                                 pickable=False,
                                                 reset_camera=False, name="picked_marker", render=False)
        self.request_render()

    def screenshot(self) -> np.ndarray:
        """(H, W, 3) uint8 of the view with the full mesh (drawn here, also when it is big)."""
        with self.full_detail():
            self.render()
            image = np.asarray(self.plotter.screenshot(return_img=True))
        self.request_render()
        return image

    def close_view(self) -> None:
        self._still_timer.stop()
        if self._still is not None:
            self._still.close()
        self.plotter.close()
