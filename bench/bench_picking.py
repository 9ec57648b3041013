"""Picking a face on a big mesh: `vtkCellPicker` (the viewer before issue #22) against the viewer's
`app.picking.FaceLocator` (a `vtkStaticCellLocator` built once per mesh).

The mesh is PSB Bust/305 (55,644 faces) split 1 -> 4 twice (`sfcn_core.prepare.subdivide`): 890,304
faces, kept in .tmp/bench_picking/ for the next run (never committed). Both pick the same random pixels
over the mesh in an off-screen render (EGL) of the viewer's camera; reported: the median and worst time
per pick, the locator's one build, and how often each gives the face an exact ray cast hits first.

Run: `PYTHONPATH=. .venv/bin/python bench/bench_picking.py [--mesh M] [--splits 2] [--picks 40]`
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DEFAULT_MESH = ROOT.parent / "shared" / "data" / "psb" / "Bust" / "305.off"


def big_mesh(path: Path, splits: int):
    from sfcn_core.mesh import from_arrays
    from sfcn_core.prepare import subdivide
    from sfcn_core.read_mesh import load_mesh

    cached = ROOT / ".tmp" / "bench_picking" / f"{path.stem}_split{splits}.npz"
    if cached.exists():
        data = np.load(cached)
        return from_arrays(data["vertices"], data["faces"])
    mesh = load_mesh(path)
    for _ in range(splits):
        mesh = subdivide(mesh)
    cached.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cached, vertices=mesh.vertices, faces=mesh.faces)
    return mesh


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    p.add_argument("--splits", type=int, default=2, help="1 -> 4 splits of every triangle")
    p.add_argument("--picks", type=int, default=40)
    args = p.parse_args(argv)
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv
    from vtkmodules.vtkRenderingCore import vtkCellPicker

    from app.picking import FaceLocator, display_ray
    from app.viewport import make_polydata
    from tests._raycast import exact_first_hit

    mesh = big_mesh(args.mesh, args.splits)
    poly = make_polydata(mesh)
    plotter = pv.Plotter(off_screen=True, window_size=(1000, 800))
    actor = plotter.add_mesh(poly, color="white")
    plotter.reset_camera()
    image = np.asarray(plotter.screenshot(return_img=True))
    background = image[0, 0]
    ys, xs = np.nonzero(np.any(image != background, axis=2))  # rows from the top
    rng = np.random.default_rng(0)
    chosen = rng.choice(len(xs), args.picks, replace=False)
    pixels = [(int(xs[i]), int(image.shape[0] - 1 - ys[i])) for i in chosen]
    renderer = plotter.renderer

    picker = vtkCellPicker()  # as the viewer set it up before
    picker.SetTolerance(0.0005)
    picker.PickFromListOn()
    picker.AddPickList(actor)
    old_faces, old_s = [], []
    for x, y in pixels:
        t0 = time.perf_counter()
        picker.Pick(x, y, 0, renderer)
        old_s.append(time.perf_counter() - t0)
        old_faces.append(int(picker.GetCellId()))

    t0 = time.perf_counter()
    locator = FaceLocator(poly)
    build_s = time.perf_counter() - t0
    new_faces, new_s = [], []
    for x, y in pixels:
        t0 = time.perf_counter()
        p0, p1 = display_ray(renderer, x, y)
        face, _ = locator.first_hit(p0, p1)
        new_s.append(time.perf_counter() - t0)
        new_faces.append(face)
    hidden = np.zeros(mesh.n_faces, bool)
    hidden[::2] = True  # an isolated label's view: every hit along the ray, the first drawn one
    hidden_s = []
    for x, y in pixels:
        t0 = time.perf_counter()
        p0, p1 = display_ray(renderer, x, y)
        locator.first_hit(p0, p1, hidden)
        hidden_s.append(time.perf_counter() - t0)
    reference = []
    triangles = mesh.triangles
    for x, y in pixels:
        p0, p1 = display_ray(renderer, x, y)
        reference.append(exact_first_hit(triangles, p0, (p1 - p0) / np.linalg.norm(p1 - p0)))
    plotter.close()

    reference = np.array(reference)
    old_right = np.mean(np.array(old_faces) == reference)
    new_right = np.mean(np.array(new_faces) == reference)
    ms = lambda v: 1000 * float(v)  # noqa: E731
    print(f"mesh: {args.mesh.name} split {args.splits}x: {mesh.n_faces:,} faces; {args.picks} picks on the mesh")
    print(f"vtkCellPicker:         median {ms(np.median(old_s)):.1f} ms, worst {ms(max(old_s)):.1f} ms per pick")
    print(f"FaceLocator build:     {build_s:.3f} s (once per mesh, at the first pick)")
    print(f"FaceLocator pick:      median {ms(np.median(new_s)):.2f} ms, worst {ms(max(new_s)):.2f} ms per pick")
    print(f"  with hidden faces:   median {ms(np.median(hidden_s)):.2f} ms (every hit along the ray)")
    print(f"speed-up per pick:     {np.median(old_s) / np.median(new_s):.0f}x; first pick (build + pick) "
          f"{(build_s + new_s[0]) / old_s[0]:.2f}x the old pick's time")
    print(f"the face an exact ray cast (Moller-Trumbore) hits first: vtkCellPicker {100 * old_right:.0f}%, "
          f"FaceLocator {100 * new_right:.0f}% of picks (the picker's tolerance takes neighbours of small faces)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
