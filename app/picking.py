"""Picking a face under the mouse through a cell locator built once per mesh.

`vtkCellPicker` without a locator tests the ray against every triangle on each click; a
`vtkStaticCellLocator` (a uniform bin grid over the cells, built in one pass) answers the same ray from the
few bins it crosses. `FaceLocator(poly)` builds it once; `first_hit(p0, p1, hidden)` is the nearest
triangle the segment p0 -> p1 (world coordinates) crosses, skipping ``hidden`` faces (an isolated label's
others are hidden, and a click must reach what is drawn behind them). `display_ray` turns a display
position into that segment, from the camera's near plane to its far plane.
"""
from __future__ import annotations

import numpy as np
from vtkmodules.vtkCommonCore import reference, vtkIdList, vtkPoints
from vtkmodules.vtkCommonDataModel import vtkGenericCell, vtkStaticCellLocator


def display_ray(renderer, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
    """World points (3,) on the near and far planes under display position (x, y) (VTK pixels, origin
    bottom left)."""
    ends = []
    for z in (0.0, 1.0):
        renderer.SetDisplayPoint(float(x), float(y), z)
        renderer.DisplayToWorld()
        world = np.array(renderer.GetWorldPoint(), dtype=np.float64)
        ends.append(world[:3] / world[3])
    return ends[0], ends[1]


class FaceLocator:
    """A static cell locator over ``poly``'s cells (cell id = face index), built at construction."""

    def __init__(self, poly):
        self.poly = poly
        self.locator = vtkStaticCellLocator()
        self.locator.SetDataSet(poly)
        self.locator.BuildLocator()
        self._cell = vtkGenericCell()

    def first_hit(self, p0, p1, hidden: np.ndarray | None = None) -> tuple[int, np.ndarray | None]:
        """(face, point (3,)) of the first visible triangle the segment p0 -> p1 crosses, or (-1, None).
        hidden: (F,) bool of faces not drawn, or None."""
        p0 = tuple(float(v) for v in p0)
        p1 = tuple(float(v) for v in p1)
        if hidden is None or not hidden.any():
            t, sub_id, cell_id = reference(0.0), reference(0), reference(-1)
            x, pcoords = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
            if not self.locator.IntersectWithLine(p0, p1, 0.0, t, x, pcoords, sub_id, cell_id, self._cell):
                return -1, None
            return int(cell_id), np.array(x)
        points, ids = vtkPoints(), vtkIdList()
        self.locator.IntersectWithLine(p0, p1, 0.0, points, ids, self._cell)
        n = ids.GetNumberOfIds()
        if n == 0:
            return -1, None
        faces = np.array([ids.GetId(i) for i in range(n)], dtype=np.int64)  # the few cells on one ray
        hits = np.array([points.GetPoint(i) for i in range(n)], dtype=np.float64)
        order = np.argsort(np.linalg.norm(hits - np.asarray(p0), axis=1))
        for i in order:
            if not hidden[faces[i]]:
                return int(faces[i]), hits[i]
        return -1, None
