"""A light stand-in for a big mesh: vertex clustering on a grid, each kept triangle remembering one
triangle of the full mesh it stands for, so the proxy is coloured by the full mesh's per-face colours with
one take. The view draws it while the camera moves and while the full mesh is drawn off the GUI thread
(`app.still`); it is built with numpy on the loader's thread, never on the GUI thread.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyvista as pv

PROXY_MIN_FACES = 20_000  # bigger meshes get a proxy and are drawn off the GUI thread (BENCHMARKS.md)
PROXY_FACES = 8_000  # about how many faces a proxy has (a quarter of the mesh's at most): light to draw
FACES_PER_DIVISION2 = 4.0  # a closed surface's clustered faces over the grid's divisions squared, about


@dataclass(frozen=True, eq=False)
class Proxy:
    """poly: the clustered PolyData (P cells); source_face: (P,) int64 the full mesh's face each proxy
    triangle takes its colour from."""

    poly: pv.PolyData
    source_face: np.ndarray

    @property
    def n_faces(self) -> int:
        return int(self.source_face.shape[0])


def proxy_divisions(n_faces: int) -> int:
    """The grid's divisions for a proxy of about min(PROXY_FACES, n_faces / 4) faces."""
    target = min(PROXY_FACES, n_faces / 4)
    return int(np.clip(np.sqrt(target / FACES_PER_DIVISION2), 8, 256))


def cluster(vertices: np.ndarray, faces: np.ndarray, divisions: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex clustering of a triangle mesh: vertices (V, 3), faces (F, 3) -> (points (C, 3) float32, the
    mean of each occupied grid cell's vertices; triangles (P, 3) int64 over those points, the faces whose
    corners fall in three different cells, each cell triple once, in the orientation of its first face;
    source (P,) int64, that first face). The grid has ``divisions`` cells along the longest side of the
    bounding box and cubic cells."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    lo = vertices.min(axis=0)
    size = max(float((vertices.max(axis=0) - lo).max()), 1e-30) / divisions
    cell = np.minimum(((vertices - lo) / size).astype(np.int64), divisions)
    n = divisions + 1
    key = (cell[:, 0] * n + cell[:, 1]) * n + cell[:, 2]
    occupied, vertex_cluster = np.unique(key, return_inverse=True)
    counts = np.bincount(vertex_cluster, minlength=len(occupied)).astype(np.float64)
    points = np.stack([np.bincount(vertex_cluster, weights=vertices[:, k], minlength=len(occupied))
                       for k in range(3)], axis=1) / counts[:, None]
    tri = vertex_cluster[faces]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    kept = np.flatnonzero(keep)
    tri = tri[kept]
    ordered = np.sort(tri, axis=1)
    c = np.int64(len(occupied))
    triple = (ordered[:, 0] * c + ordered[:, 1]) * c + ordered[:, 2]
    _, first = np.unique(triple, return_index=True)
    first.sort()  # the proxy's triangles in the full mesh's face order
    return points.astype(np.float32), tri[first], kept[first]


def make_proxy(vertices: np.ndarray, faces: np.ndarray, divisions: int | None = None) -> Proxy:
    """The `Proxy` of a mesh given as vertices (V, 3) and faces (F, 3), on a grid of ``divisions`` (None:
    `proxy_divisions`); no GL: built on a worker thread."""
    divisions = proxy_divisions(len(faces)) if divisions is None else divisions
    points, triangles, source = cluster(vertices, faces, divisions)
    return Proxy(pv.PolyData.from_regular_faces(points, triangles), source)
