"""Accuracy on meshes "from elsewhere": PSB shapes changed the ways real files differ from the benchmark's.

For each shape, `pipeline.segment` (automatic category, as a user runs it) on the file as it is and on
copies that are inside out, have 30% of their windings reversed, are split along one or eight seams (each
piece its own vertices, as UV seams and flat-shading exports split them; eight once more with every copy
moved by up to 1e-5 of the diagonal, as seams whose sides were written apart, and as eight slabs each moved
by 0.1% of the diagonal, as parts modelled apart that touch) or into a triangle soup, scaled by
1000 or 1/1000, moved 5,000 units away, turned, given vertex noise (0.1 to 0.6% of the diagonal), holes,
half their triangles subdivided (T-junction cracks along the border) or decimated to 1,500 triangles, or
carrying triangles that are no surface (`repair.surface_of`: double-sided, written twice, a repeated corner,
specks of debris; a speck is scored against the label of the triangle nearest it), or hiding parts inside
(hollowed for printing: an inner wall 1% of the diagonal in, the marching-cubes level set of VTK's signed
distance; six closed balls modelled within the shape), each hidden triangle scored likewise, or beside a
copy of itself (two objects in one file).
Prints the area-weighted accuracy after the graph cut against the shape's ground truth (carried to the
changed triangles), or the wrong category chosen. The bundled model trained on these shapes, so compare
each row with the "as is" row, not with cross-validated figures.

    .venv/bin/python bench/bench_robustness.py [--model M] [--shapes Human/6 Chair/115 ...] [--rows WORD ...]
                                               [--noise-check]

``--noise-check`` first counts the dataset's meshes that `prepare.denoise` would smooth (it should be
none: the bundled models were trained and scored on them as they are); with `--shapes` and no names, that alone.
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sfcn_core import metrics  # noqa: E402
from sfcn_core.evaluate import truth_ids  # noqa: E402
from sfcn_core.labels import read_labels  # noqa: E402
from sfcn_core.mesh import from_arrays  # noqa: E402
from sfcn_core.pipeline import load_default_models, load_models, segment  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402
from sfcn_core.repair import is_noisy, merge_coincident_vertices, normalise_placement, orient_faces  # noqa: E402

SHAPES = ("Human/6", "Chair/115", "Vase/362", "FourLeg/390")


def _reversed(faces, share, seed):
    out = faces.copy()
    flip = np.random.default_rng(seed).random(len(faces)) < share
    out[flip] = faces[flip][:, ::-1]
    return out


def _split(mesh, piece):
    """Each piece (F,) int its own copy of the vertices."""
    return np.tile(mesh.vertices, (int(piece.max()) + 1, 1)), mesh.faces + piece[:, None] * mesh.n_vertices


def _subdivide_half(mesh):
    """Midpoint-subdivide the triangles right of the median centroid: (vertices, faces, parent (F',))."""
    v, f = mesh.vertices, mesh.faces
    chosen = mesh.face_centroids[:, 0] > np.median(mesh.face_centroids[:, 0])
    a, b, c = f[chosen].T
    n, k = len(v), int(chosen.sum())
    ab, bc, ca = n + np.arange(k), n + k + np.arange(k), n + 2 * k + np.arange(k)
    vertices = np.r_[v, (v[a] + v[b]) / 2, (v[b] + v[c]) / 2, (v[c] + v[a]) / 2]
    faces = np.r_[f[~chosen], np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]]
    parent = np.r_[np.flatnonzero(~chosen), np.tile(np.flatnonzero(chosen), 4)]
    return vertices, faces, parent


def variants(mesh):
    """(name, vertices, faces, parent (F',): the original triangle each triangle's label comes from)."""
    import fast_simplification
    from scipy.spatial.transform import Rotation

    v, f = mesh.vertices, mesh.faces
    every = np.arange(mesh.n_faces)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    rng = np.random.default_rng(0)
    yield "as is", v, f, every
    yield "inside out", v, f[:, ::-1], every
    yield "30% windings reversed", v, _reversed(f, 0.3, 1), every
    c = mesh.face_centroids
    yield "one seam", *_split(mesh, (c[:, 0] > np.median(c[:, 0])).astype(int)), every
    eight = _split(mesh, np.digitize(c[:, 1], np.quantile(c[:, 1], np.linspace(0, 1, 9)[1:-1])))
    yield "eight seams", *eight, every
    apart = np.random.default_rng(3).uniform(-1e-5, 1e-5, eight[0].shape) * diag  # its own draws: the rest as before
    yield "eight seams, sides 1e-5 of the diagonal apart", eight[0] + apart, eight[1], every
    shift = np.random.default_rng(4).normal(size=(8, 3))  # one copy of the vertices per slab, each moved apart
    shift *= 1e-3 * diag / np.linalg.norm(shift, axis=1, keepdims=True)
    slabs = eight[0] + np.repeat(shift, mesh.n_vertices, axis=0)
    yield "eight slabs, 0.1% of the diagonal apart", slabs, eight[1], every
    yield "triangle soup", v[f.reshape(-1)], np.arange(3 * mesh.n_faces).reshape(-1, 3), every
    yield "scaled x1000", v * 1000.0, f, every
    yield "scaled x1/1000", v * 1e-3, f, every
    yield "moved 5,000 units", v + 5000.0, f, every
    yield "turned", v @ Rotation.random(random_state=1).as_matrix().T, f, every
    yield "noise 0.1% of the diagonal", v + rng.normal(0, 1e-3 * diag, v.shape), f, every
    yield "noise 0.3% of the diagonal", v + rng.normal(0, 3e-3 * diag, v.shape), f, every
    more_noise = np.random.default_rng(2)  # its own generator: the rows below draw as before it was added
    yield "noise 0.2% of the diagonal", v + more_noise.normal(0, 2e-3 * diag, v.shape), f, every
    yield "noise 0.6% of the diagonal", v + more_noise.normal(0, 6e-3 * diag, v.shape), f, every
    keep = np.flatnonzero(rng.random(mesh.n_faces) > 0.05)
    yield "5% of triangles removed", v, f[keep], keep
    yield "double-sided (each triangle twice, reversed)", v, np.r_[f, f[:, ::-1]], np.r_[every, every]
    own = np.random.default_rng(5)  # its own generator: the rows above draw as before these were added
    twice = own.choice(mesh.n_faces, mesh.n_faces // 10, replace=False)
    yield "a tenth of the triangles written twice", v, np.r_[f, f[twice]], np.r_[every, twice]
    edge = own.choice(mesh.n_faces, mesh.n_faces // 20, replace=False)
    yield "5% more triangles, each an edge (a repeated corner)", v, np.r_[f, f[edge][:, [0, 1, 1]]], np.r_[every, edge]
    specks = v.min(axis=0) + own.random((300, 1, 3)) * np.ptp(v, axis=0) + own.normal(0, 1e-3 * diag, (300, 3, 3))
    _, under = cKDTree(c).query(specks.mean(axis=1))
    yield ("300 specks of debris (1e-3 of the diagonal)", np.r_[v, specks.reshape(-1, 3)],
           np.r_[f, len(v) + np.arange(900).reshape(-1, 3)], np.r_[every, under])
    yield "half subdivided (cracks)", *_subdivide_half(mesh)
    points, low = fast_simplification.simplify(v, f, target_reduction=1 - 1500 / mesh.n_faces)
    low_mesh = from_arrays(points, low)
    _, nearest = cKDTree(c).query(low_mesh.face_centroids)
    yield "decimated to 1,500 triangles", points, low, nearest
    yield from _hidden_inside(mesh, c, diag)
    beside = np.array([1.3 * np.ptp(v[:, 0]), 0.0, 0.0])
    yield "two copies side by side", np.r_[v, v + beside], np.r_[f, f + len(v)], np.r_[every, every]


def _hidden_inside(mesh, centroids, diag):
    """The rows that hide parts inside the shape, from one grid of VTK's signed distance to it (negative
    inside, the windings outward first)."""
    import pyvista as pv

    oriented = orient_faces(merge_coincident_vertices(mesh))
    v, f = oriented.vertices, oriented.faces
    n = 64
    low, high = v.min(axis=0) - 0.03 * diag, v.max(axis=0) + 0.03 * diag
    grid = pv.ImageData(dimensions=(n, n, n), spacing=(high - low) / (n - 1), origin=low)
    grid = grid.compute_implicit_distance(pv.PolyData(v, np.c_[np.full(len(f), 3), f].reshape(-1)))
    tree = cKDTree(centroids)

    def with_hidden(points, faces):
        _, nearest = tree.query(points[faces].mean(axis=1))
        return np.r_[v, points], np.r_[f, faces + len(v)], np.r_[np.arange(len(f)), nearest]

    wall = grid.contour([-0.01 * diag], scalars="implicit_distance").triangulate().clean()
    yield "hollowed (an inner wall 1% of the diagonal in)", *with_hidden(
        np.asarray(wall.points), wall.faces.reshape(-1, 4)[:, 1:])
    ball = pv.Icosphere(radius=0.01 * diag, nsub=2)
    deep = np.asarray(grid.points)[np.asarray(grid["implicit_distance"]) < -0.02 * diag]
    centres = deep[np.random.default_rng(6).choice(len(deep), 6, replace=False)]
    ball_faces = ball.faces.reshape(-1, 4)[:, 1:]
    yield "six closed balls modelled within", *with_hidden(
        (np.asarray(ball.points)[None] + centres[:, None]).reshape(-1, 3),
        (ball_faces[None] + ball.n_points * np.arange(6)[:, None, None]).reshape(-1, 3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "psb"))
    parser.add_argument("--model", nargs="+", help="model files (default: the bundled models)")
    parser.add_argument("--shapes", nargs="*", default=list(SHAPES),
                        help="Category/id of PSB shapes (none: only --noise-check)")
    parser.add_argument("--rows", nargs="+", help="only the rows whose name holds one of these words")
    parser.add_argument("--noise-check", action="store_true",
                        help="also count the dataset's meshes that the preparation would smooth as noisy")
    args = parser.parse_args()
    if args.noise_check:
        from sfcn_core import datasets

        shapes = datasets.discover(args.data)
        noisy = [str(s.mesh_path) for s in tqdm(shapes, desc="noise check")
                 if is_noisy(normalise_placement(orient_faces(merge_coincident_vertices(load_mesh(s.mesh_path)))))]
        print(f"meshes the preparation smooths as noisy: {len(noisy)} of {len(shapes)} {noisy}")
    models = load_models(args.model) if args.model else load_default_models()
    warnings.simplefilter("ignore")
    table = {}
    for name in args.shapes:
        category = name.split("/")[0]
        path = Path(args.data) / f"{name}.off"
        mesh = load_mesh(path)
        truth = read_labels(path.with_name(path.stem + "_labels.txt"), mesh)
        for variant, vertices, faces, parent in variants(mesh):
            if args.rows and not any(word in variant for word in args.rows):
                continue
            changed = from_arrays(vertices, faces)
            t0 = time.perf_counter()
            seg = segment(changed, models)
            seconds = time.perf_counter() - t0
            if seg.category != category:
                cell = f"{seg.category}!"
            else:
                ids = truth_ids(truth.labels[parent], truth.names, seg.label_names, seg.category)
                cell = f"{metrics.area_accuracy(changed, seg.labels, ids):.3f}"
            table.setdefault(variant, {})[name] = cell
            print(f"{name:12s} {variant:30s} {cell:>10s}  {seconds:5.2f} s", flush=True)
    print()
    print("| file | " + " | ".join(args.shapes) + " |")
    print("|---|" + "---|" * len(args.shapes))
    for variant, row in table.items():
        print(f"| {variant} | " + " | ".join(row[s] for s in args.shapes) + " |")


if __name__ == "__main__":
    main()
