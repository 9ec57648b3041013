"""Accuracy on PSB shapes made messy the ways models from elsewhere are: refined in parts (T-junction
cracks and uneven density), made of parts that touch without sharing vertices, decimated, double-sided and
carrying specks of debris, hollowed, beside a copy of themselves, or with vertex noise.

For every ``--every``-th PSB shape from the second (38 at the default 8), `pipeline.segment` with the
automatic category, as a user runs it, on the shape as it is and on copies:

* ``half subdivided``: the triangles right of the median centroid midpoint-subdivided once
  (`bench_robustness._subdivide_half`: T-junctions along the seam, four times the density on one side);
* ``labelled parts apart``: each labelled part its own copy of the vertices, moved by 0.1% of the
  diagonal in a random direction (the cut cannot cross a part's border, which is the truth's here, so
  this one reads high);
* ``slabs apart``: the same with eight slabs across the shape's y extent instead of its parts;
* ``decimated to 1,500``: `fast_simplification` to 1,500 triangles (its output can hold triangles folded
  back onto each other on the same corners);
* ``double-sided with specks``: every triangle twice, the second reversed, and 300 lone triangles of 1e-3
  of the diagonal scattered in the bounding box (`repair.surface_of`; a speck is scored against the
  label of the triangle nearest it);
* ``hollowed``: an inner wall 1% of the diagonal in, as hollowing for printing leaves
  (`bench_robustness._hidden_inside`: a level set of VTK's signed distance; each wall triangle scored
  against the label of the triangle nearest it);
* ``two side by side``: the shape and a copy of it 1.3 of its x extent along x (two objects in one file);
* ``noise 0.1%``, ``0.3%``, ``0.6%``: every vertex moved by Gaussian noise of that standard deviation per
  coordinate, as a fraction of the diagonal (a raw scan, a jittered export).

Prints each shape's area-weighted accuracy after the cut (``Name!`` where the category chosen was wrong),
then per copy the number of right categories, the mean with a wrong category counted as 0, and the mean
where the category is right. The bundled models trained on these shapes as they are.

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python bench/bench_messy_meshes.py [--every 8] [--copies ...]
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_robustness import _hidden_inside, _subdivide_half  # noqa: E402

from sfcn_core import datasets, metrics  # noqa: E402
from sfcn_core.evaluate import truth_ids  # noqa: E402
from sfcn_core.labels import read_labels  # noqa: E402
from sfcn_core.mesh import from_arrays  # noqa: E402
from sfcn_core.pipeline import load_default_models, segment  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

NOISE = {"noise 0.1%": 1e-3, "noise 0.3%": 3e-3, "noise 0.6%": 6e-3}
COPIES = ("as is", "half subdivided", "labelled parts apart", "slabs apart", "decimated to 1,500",
          "double-sided with specks", "hollowed", "two side by side", *NOISE)


def _pieces_apart(mesh, piece, gap=1e-3, seed=0):
    """(vertices, faces): each piece (F,) int its own copy of the vertices, moved by ``gap`` of the
    diagonal in a random direction."""
    n = int(piece.max()) + 1
    diagonal = np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    shift = np.random.default_rng(seed).normal(size=(n, 3))
    shift *= gap * diagonal / np.linalg.norm(shift, axis=1, keepdims=True)
    vertices = np.tile(mesh.vertices, (n, 1)) + np.repeat(shift, mesh.n_vertices, axis=0)
    return vertices, mesh.faces + piece[:, None] * mesh.n_vertices


def copies(mesh, labels, wanted=COPIES):
    """(name, vertices, faces, parent (F',): the triangle of ``mesh`` each triangle comes from); the
    hollowed copy only when ``wanted`` (its signed distance takes seconds)."""
    every = np.arange(mesh.n_faces)
    yield "as is", mesh.vertices, mesh.faces, every
    yield "half subdivided", *_subdivide_half(mesh)
    yield "labelled parts apart", *_pieces_apart(mesh, labels - labels.min()), every
    y = mesh.face_centroids[:, 1]
    slab = np.digitize(y, np.quantile(y, np.linspace(0, 1, 9)[1:-1]))
    yield "slabs apart", *_pieces_apart(mesh, slab), every
    import fast_simplification

    points, low = fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=1 - 1500 / mesh.n_faces)
    _, nearest = cKDTree(mesh.face_centroids).query(from_arrays(points, low).face_centroids)
    yield "decimated to 1,500", points, low, nearest
    v, f = mesh.vertices, mesh.faces
    rng = np.random.default_rng(0)
    specks = v.min(axis=0) + rng.random((300, 1, 3)) * np.ptp(v, axis=0)
    specks = specks + rng.normal(0, 1e-3 * np.linalg.norm(np.ptp(v, axis=0)), (300, 3, 3))
    _, under = cKDTree(mesh.face_centroids).query(specks.mean(axis=1))
    yield ("double-sided with specks", np.r_[v, specks.reshape(-1, 3)],
           np.r_[f, f[:, ::-1], len(v) + np.arange(900).reshape(-1, 3)], np.r_[every, every, under])
    if "hollowed" in wanted:
        _, *hollowed = next(_hidden_inside(mesh, mesh.face_centroids, float(np.linalg.norm(np.ptp(v, axis=0)))))
        yield "hollowed", *hollowed
    beside = np.array([1.3 * np.ptp(v[:, 0]), 0.0, 0.0])
    yield "two side by side", np.r_[v, v + beside], np.r_[f, f + len(v)], np.r_[every, every]
    noise = np.random.default_rng(7)  # its own generator: the copies above draw as before these were added
    for name, level in NOISE.items():
        yield name, v + noise.normal(0, level * np.linalg.norm(np.ptp(v, axis=0)), v.shape), f, every


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "psb"))
    parser.add_argument("--every", type=int, default=8)
    parser.add_argument("--copies", nargs="+", default=list(COPIES), choices=COPIES)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    models = load_default_models()
    scores = {name: [] for name in args.copies}
    for shape in datasets.discover(args.data)[1::args.every]:
        mesh = load_mesh(shape.mesh_path)
        truth = read_labels(shape.label_path, mesh)
        cells = []
        for name, vertices, faces, parent in copies(mesh, truth.labels, args.copies):
            if name not in scores:
                continue
            changed = from_arrays(vertices, faces)
            seg = segment(changed, models)
            if seg.category != shape.category:
                scores[name].append(None)
                cells.append(f"{seg.category}!")
                continue
            ids = truth_ids(truth.labels[parent], truth.names, seg.label_names, seg.category)
            scores[name].append(metrics.area_accuracy(changed, seg.labels, ids))
            cells.append(f"{scores[name][-1]:.3f}")
        print(f"{shape.category}/{shape.shape_id:6s} " + "  ".join(f"{c:>10s}" for c in cells), flush=True)
    print()
    print("| copy | shapes | category right | mean (0 where wrong) | mean where right |")
    print("|---|---|---|---|---|")
    for name, values in scores.items():
        right = [v for v in values if v is not None]
        print(f"| {name} | {len(values)} | {len(right)} | {np.mean([v or 0.0 for v in values]):.4f} | "
              f"{np.mean(right) if right else float('nan'):.4f} |")


if __name__ == "__main__":
    main()
