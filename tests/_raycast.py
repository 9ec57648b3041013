"""The independent reference for picking that the GUI tests and bench/bench_picking.py share: an exact ray
cast against every triangle (no locator, no VTK picker), to check what the viewer picks."""
from __future__ import annotations

import numpy as np


def camera_ray(renderer, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), unit direction (3,)) of the ray from the camera through display position (x, y) (VTK
    pixels, origin bottom left), worked out from the camera, apart from `app.picking.display_ray`."""
    renderer.SetDisplayPoint(x, y, 0.0)
    renderer.DisplayToWorld()
    world = np.array(renderer.GetWorldPoint())
    world = world[:3] / world[3]
    origin = np.array(renderer.GetActiveCamera().GetPosition())
    direction = world - origin
    return origin, direction / np.linalg.norm(direction)


def exact_first_hit(triangles: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> int:
    """Möller-Trumbore over all triangles (T, 3, 3): the index of the nearest one the ray (origin (3,),
    direction (3,)) hits at t > 0, or -1."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    # parallel to the triangle's plane (relative to its size, so tiny triangles of a fine mesh still count)
    ok = np.abs(det) > 1e-12 * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return int(np.flatnonzero(hit)[np.argmin(t[hit])]) if hit.any() else -1
