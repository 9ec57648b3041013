"""Drawing a big mesh off the GUI thread: a worker thread with its own off-screen render window (EGL)
draws the full mesh as the view shows it, and hands back the picture, which the view shows behind its
overlays. With software OpenGL one frame of a mesh of millions of faces takes seconds; drawn on the GUI
thread it would freeze the window that long (BENCHMARKS.md, "Viewer stalls: drawing off the GUI thread").

The view sends a `Scene`, a snapshot made on the GUI thread (copies of the camera, lights, surface
properties and lookup table, and the shown colour array when it changed): the worker never reads an object
the GUI thread may change. Only the latest request is drawn; the answer carries the request's token, and
the view shows the picture only while the token still describes what it shows.
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field

import numpy as np
from PySide6 import QtCore

WORKER_NICE = 10  # the worker (and the rasteriser threads its GL context starts) yields the cores to the GUI


@dataclass(eq=False)
class Scene:
    """What to draw, copied on the GUI thread. geometry: (points (V, 3) float32, faces (F, 3)) arrays read,
    never written; geometry_id: changes when the mesh does; colours: (name, (F, C) array) when the shown
    colour array changed since the last request, else None; colour_id: which colours to draw (None: the
    plain surface); the vtk objects are copies the worker owns."""

    geometry_id: int
    geometry: tuple[np.ndarray, np.ndarray]
    normals: np.ndarray | None
    colour_id: object
    colours: tuple[str, np.ndarray] | None
    colour_mode: int  # the mapper's: RGB(A) as they are (categorical) or mapped through ``lut``
    lut: object
    scalar_range: tuple[float, float]
    prop: object
    backface: object
    force_opaque: bool
    camera: object
    lights: list
    size: tuple[int, int]
    background: tuple[tuple[float, ...], tuple[float, ...] | None]
    extra: dict = field(default_factory=dict)


def vtk_polydata(points: np.ndarray, faces: np.ndarray):
    """A vtkPolyData of triangles viewing ``points`` (V, 3) float32 and ``faces`` (F, 3) int64 without
    copying them (the arrays must outlive it)."""
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    points = np.ascontiguousarray(points)
    connectivity = np.ascontiguousarray(faces, dtype=np.int64).ravel()
    offsets = np.arange(0, len(connectivity) + 1, 3, dtype=np.int64)
    vtk_points = vtkPoints()
    vtk_points.SetData(numpy_support.numpy_to_vtk(points, deep=False))
    cells = vtkCellArray()
    cells.SetData(numpy_support.numpy_to_vtkIdTypeArray(offsets, deep=False),
                  numpy_support.numpy_to_vtkIdTypeArray(connectivity, deep=False))
    poly = vtkPolyData()
    poly.SetPoints(vtk_points)
    poly.SetPolys(cells)
    poly._keep = (points, connectivity, offsets)  # the VTK arrays view these
    return poly


class StillRenderer(QtCore.QObject):
    """The worker: `request(token, scene)` from the GUI thread; `imageReady(token, vtkImageData)` comes
    back on it (queued). `failed(message)` once if the worker cannot draw (no EGL): the view then draws
    on the GUI thread as before. ``seconds``: the last drawing's time on the worker."""

    imageReady = QtCore.Signal(object, object)
    failed = QtCore.Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self._lock = threading.Condition()
        self._pending = None  # (token, scene): the latest request not yet taken
        self._thread: threading.Thread | None = None
        self._stop = False
        self._drawing = False
        self.seconds = 0.0
        self.drawn = 0  # pictures made (tests)

    def request(self, token, scene: Scene) -> None:
        with self._lock:
            if self._pending is not None and scene.colours is None:  # the dropped request's colours are new
                scene.colours = self._pending[1].colours
            self._pending = (token, scene)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="still-render", daemon=True)
                self._thread.start()
            self._lock.notify()

    def busy(self) -> bool:
        """A request is waiting or being drawn."""
        with self._lock:
            return self._pending is not None or self._drawing

    def close(self) -> None:
        with self._lock:
            self._stop = True
            self._pending = None
            self._lock.notify()
        if self._thread is not None:
            self._thread.join(timeout=1.0)  # a drawing in progress ends by itself; closing does not wait for it

    # -- worker thread -------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICE)
        except (OSError, AttributeError):
            pass
        try:
            pipeline = _Pipeline()
        except Exception as exc:  # noqa: BLE001 - no off-screen GL here: the view draws as before
            self.failed.emit(f"{type(exc).__name__}: {exc}")
            return
        try:
            while True:
                with self._lock:
                    while self._pending is None and not self._stop:
                        self._lock.wait()
                    if self._stop:
                        return
                    token, scene = self._pending
                    self._pending = None
                    self._drawing = True
                import time

                started = time.perf_counter()
                image = pipeline.draw(scene)
                self.seconds = time.perf_counter() - started
                self.drawn += 1
                with self._lock:
                    self._drawing = False
                    superseded = self._pending is not None
                if not superseded and not self._stop:
                    try:
                        self.imageReady.emit(token, image)
                    except RuntimeError:  # the view went while this was drawn
                        return
        finally:
            pipeline.close()


class _Pipeline:
    """The worker's own render window, renderer, mapper and actor (made and used on the worker only)."""

    def __init__(self):
        from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper, vtkRenderer, vtkWindowToImageFilter
        from vtkmodules.vtkRenderingOpenGL2 import vtkEGLRenderWindow

        self.window = vtkEGLRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.SetMultiSamples(0)
        # without a usable EGL (no libEGL vendor, no device) VTK only warns here and its first Render()
        # crashes the process: ask for the context now and refuse without one
        self.window.Initialize()
        if self.window.GetGenericContext() is None or not self.window.SupportsOpenGL():
            raise RuntimeError("no EGL context for off-screen drawing")
        self.renderer = vtkRenderer()
        self.renderer.SetAutomaticLightCreation(False)
        self.window.AddRenderer(self.renderer)
        self.mapper = vtkPolyDataMapper()
        self.mapper.SetScalarModeToUseCellFieldData()
        self.actor = vtkActor()
        self.actor.SetMapper(self.mapper)
        self.renderer.AddActor(self.actor)
        self.grab = vtkWindowToImageFilter()
        self.grab.SetInput(self.window)
        self.grab.ReadFrontBufferOff()
        self.grab.ShouldRerenderOff()
        self.poly = None
        self.geometry_id = None
        self.colour_name = None

    def draw(self, s: Scene):
        from vtkmodules.util import numpy_support
        from vtkmodules.vtkCommonDataModel import vtkImageData

        if s.geometry_id != self.geometry_id:
            self.poly = vtk_polydata(*s.geometry)
            self.mapper.SetInputData(self.poly)
            self.geometry_id = s.geometry_id
            self.colour_name = None
        point_data = self.poly.GetPointData()
        if s.normals is not None and point_data.GetNormals() is None:
            normals = numpy_support.numpy_to_vtk(np.ascontiguousarray(s.normals), deep=False)
            normals.SetName("Normals")
            point_data.SetNormals(normals)
            self.poly._normals = s.normals
        if s.colours is not None:
            name, values = s.colours
            array = numpy_support.numpy_to_vtk(values, deep=False)
            array.SetName(name)
            cells = self.poly.GetCellData()
            if self.colour_name is not None and self.colour_name != name:
                cells.RemoveArray(self.colour_name)
            cells.AddArray(array)
            self.poly._colours = values
            self.colour_name = name
        if s.colour_id is None or self.colour_name is None:
            self.mapper.ScalarVisibilityOff()
        else:
            self.mapper.SelectColorArray(self.colour_name)
            self.mapper.SetColorMode(s.colour_mode)
            if s.lut is not None:
                self.mapper.SetLookupTable(s.lut)
                self.mapper.SetScalarRange(*s.scalar_range)
                self.mapper.SetUseLookupTableScalarRange(False)
            self.mapper.ScalarVisibilityOn()
        self.actor.SetProperty(s.prop)
        self.actor.SetBackfaceProperty(s.backface)
        self.actor.SetForceOpaque(s.force_opaque)
        self.renderer.RemoveAllLights()
        for light in s.lights:
            self.renderer.AddLight(light)
        self.renderer.SetActiveCamera(s.camera)
        bottom, top = s.background
        self.renderer.SetBackground(*bottom)
        if top is not None:
            self.renderer.SetBackground2(*top)
        self.renderer.SetGradientBackground(top is not None)
        if tuple(self.window.GetSize()) != tuple(s.size):
            self.window.SetSize(*s.size)
        self.window.Render()
        self.grab.Modified()
        self.grab.Update()
        image = vtkImageData()
        image.DeepCopy(self.grab.GetOutput())
        return image

    def close(self) -> None:
        self.window.Finalize()
