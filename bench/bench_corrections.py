"""Corrections by strokes (issue #20): a simulated user corrects segmentations stroke after stroke.

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python bench/bench_corrections.py [--per-category 2]
        [--categories Human Chair ...] [--human-other 12] [--coseg 10] [--strokes 5] [--sizes 20000 200000]
        [--models FOLD_MODEL.safetensors:I ... --folds K] [--human-halves runs/human]

The user: segment a shape (the bundled model, the shape's category given); then, stroke after stroke, take
the largest (by area) connected region of wrongly labelled faces, paint its face farthest from the region's
border (surface distance over the face graph) and that face's neighbours within 2 face steps that share its
true label, with that true label, and refine (`corrections.Corrector.refine` with all strokes so far). A true
label the model does not know is a label the user added (``n_labels`` = L + 1).

Printed: the mean area-weighted accuracy after 0, 1, 3 and 5 strokes, the mean number of strokes to reach
0.95 (0 if the segmentation already does, ``strokes + 1`` if never), and the median time of one stroke's
refinement at the shapes' own sizes and on one mesh subdivided to about 20k and 200k faces.

Shapes: by default a deterministic sample of the PSB development set, ``--per-category`` shapes a category
(the first ones by id). The bundled model was trained on every PSB shape, so its 0-stroke accuracy there
is optimistic (the bench says so). Shapes the model never saw: ``--human-other N`` SCAPE/FAUST humans from
../shared/data/human_other/Human (PSB Human label names). With fold models (``--models PATH:FOLD``, each
holding out fold FOLD of ``--folds K`` of `datasets.kfold` with ``--seed``), each model corrects the shapes
of its held-out fold instead of the PSB sample. ``--coseg N``: N COSEG chairs and vases (segmented as PSB
Chair and Vase); COSEG's labels have no names (segment_k), so each is mapped to the model's label that
agrees most with it on 5 other shapes of its set, one to one (`coseg_name_map`; the mapping is printed; a
COSEG part whose PSB counterpart the model misses maps wrongly, which makes those figures approximate).
``--human-halves RUNS``: also the PSB humans held out of the Human heads by halves, as
scripts/train_human_head.sh RUNS leaves them (RUNS/half_<h>.safetensors corrects RUNS/data/half_<h>_test;
their trunk saw those humans, so the 0-stroke figure is optimistic).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sfcn_core import datasets, evaluate, metrics  # noqa: E402
from sfcn_core.corrections import Corrector  # noqa: E402
from sfcn_core.labels import read_labels  # noqa: E402
from sfcn_core.pipeline import load_models, segment  # noqa: E402
from sfcn_core.prepare import subdivide  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
PSB = DATA / "psb"
HUMAN_OTHER = DATA / "human_other"
COSEG = DATA / "coseg"
TARGET = 0.95
STROKE_HOPS = 2
# subdivided once for the speed figures: 5,274 -> 21,096 and 50,382 -> 201,528 faces
SPEED_MESHES = {20_000: (ROOT / "resources" / "samples" / "human_9.off", "Human"),
                200_000: (PSB / "Armadillo" / "285.off", "Armadillo")}


class HardOnly(Corrector):
    """The baseline (``--hard-only``): the strokes only as hard constraints in the cut, no spread."""

    def boost(self, faces, labels, smoothness):
        return np.full(self.n_faces, -1, dtype=np.int64), np.zeros(self.n_faces)


CORRECTOR = {"class": Corrector}  # HardOnly with --hard-only


# -- the simulated user ------------------------------------------------------------------------
def _region_graph(mesh, keep: np.ndarray, weights: np.ndarray | None = None) -> scipy.sparse.csr_matrix:
    """The face graph restricted to the faces ``keep`` (F,) bool, edges weighted by ``weights`` (A,) or 1."""
    a, b = mesh.face_adjacency.T
    both = keep[a] & keep[b]
    w = np.ones(both.sum()) if weights is None else weights[both]
    n = mesh.n_faces
    return scipy.sparse.coo_matrix((np.r_[w, w], (np.r_[a[both], b[both]], np.r_[b[both], a[both]])),
                                   shape=(n, n)).tocsr()


def next_stroke(mesh, labels: np.ndarray, truth: np.ndarray, steps: np.ndarray):
    """(faces, label) of the user's next stroke, or None when nothing is wrong: the face of the largest
    wrong region (by area) farthest from the region's border, with its neighbours within `STROKE_HOPS` face
    steps of the same true label. ``steps`` (A,) are the centroid distances of the face adjacency pairs."""
    wrong = (labels != truth) & (truth >= 0)
    if not wrong.any():
        return None
    _, component = scipy.sparse.csgraph.connected_components(_region_graph(mesh, wrong), directed=False)
    component = np.where(wrong, component, -1)
    area = np.bincount(component[wrong], weights=mesh.face_areas[wrong])
    region = component == int(area.argmax())
    a, b = mesh.face_adjacency.T
    cut = region[a] != region[b]
    border = np.unique(np.where(region[a[cut]], a[cut], b[cut]))
    if border.size == 0:  # the region is a whole component: its farthest face from any one of its faces
        border = np.flatnonzero(region)[:1]
    inside = _region_graph(mesh, region, steps)
    depth = scipy.sparse.csgraph.dijkstra(inside, indices=border, min_only=True)
    centre = int(np.flatnonzero(region)[np.argmax(np.where(np.isfinite(depth[region]), depth[region], -1))])
    same = truth == truth[centre]
    near = scipy.sparse.csgraph.dijkstra(_region_graph(mesh, same), indices=[centre], unweighted=True,
                                         limit=STROKE_HOPS)
    return np.flatnonzero(np.isfinite(near)), int(truth[centre])


def correct(mesh, probabilities, label_costs, truth, smoothness, n_strokes):
    """Accuracies after 0..n_strokes strokes (n_strokes + 1,), each stroke's refine seconds, and the seconds of
    the first, stroke-free refine (the plain cut the corrector caches)."""
    n_labels = probabilities.shape[1] + int(truth.max() >= probabilities.shape[1])
    corrector = CORRECTOR["class"](mesh, probabilities, label_costs, n_labels=n_labels)
    started = time.perf_counter()
    labels = corrector.refine(np.zeros(0, np.int64), np.zeros(0, np.int64), smoothness)  # the plain cut, cached
    plain_seconds = time.perf_counter() - started
    a, b = mesh.face_adjacency.T
    steps = np.linalg.norm(mesh.face_centroids[a] - mesh.face_centroids[b], axis=1)
    accuracy, seconds = [metrics.area_accuracy(mesh, labels, truth)], []
    faces, stroke_labels = np.zeros(0, np.int64), np.zeros(0, np.int64)
    for _ in range(n_strokes):
        stroke = next_stroke(mesh, labels, truth, steps)
        if stroke is None:
            accuracy.append(accuracy[-1])
            continue
        faces = np.r_[faces, stroke[0]]
        stroke_labels = np.r_[stroke_labels, np.full(stroke[0].size, stroke[1])]
        started = time.perf_counter()
        labels = corrector.refine(faces, stroke_labels, smoothness)
        seconds.append(time.perf_counter() - started)
        assert np.array_equal(labels[faces], stroke_labels)
        accuracy.append(metrics.area_accuracy(mesh, labels, truth))
    return np.array(accuracy), seconds, plain_seconds


def strokes_to(accuracy: np.ndarray, target: float) -> int:
    hit = np.flatnonzero(accuracy >= target)
    return int(hit[0]) if hit.size else accuracy.size


# -- shapes ------------------------------------------------------------------------------------
def psb_sample(per_category: int, categories) -> list[datasets.Shape]:
    return first_per_category(evaluate.select_shapes(PSB, categories), per_category)


def first_per_category(shapes, per_category: int) -> list[datasets.Shape]:
    out: dict[str, list] = {}
    for shape in shapes:  # sorted by category and natural id
        out.setdefault(shape.category, [])
        if len(out[shape.category]) < per_category:
            out[shape.category].append(shape)
    return [s for group in out.values() for s in group]


def human_other_sample(n: int) -> list[datasets.Shape]:
    shapes = [s for s in datasets.discover(HUMAN_OTHER) if s.category == "Human"]
    if n >= len(shapes):
        return shapes
    pick = np.linspace(0, len(shapes) - 1, n).round().astype(int)  # spread over SCAPE and FAUST
    return [shapes[i] for i in pick]


def run_shape(shape, models, n_strokes, category=None, rename=None):
    """correct() on one labelled shape segmented with its category (``category`` overrides the dataset's);
    ``rename`` maps the ground truth's label names to the model's."""
    category = category or shape.category
    mesh = load_mesh(shape.mesh_path)
    truth_file = read_labels(shape.label_path, mesh, seg_base=shape.seg_base)
    seg = segment(mesh, models, category=category)
    names = [rename.get(n, n) for n in truth_file.names] if rename else truth_file.names
    truth = evaluate.truth_ids(truth_file.labels, names, seg.label_names, category)
    return correct(seg.prepared.mesh, seg.probabilities, seg.label_costs, truth, seg.smoothness, n_strokes)


def coseg_name_map(shapes, models, category: str) -> dict[str, str]:
    """{COSEG name (segment_k): model label name}, one to one: the assignment under which the model's labels
    cover most of the COSEG labels' area on ``shapes`` segmented as ``category`` (calibration shapes, not the
    ones corrected; COSEG's ids carry no names): `evaluate.matched_names`, as `sfcn eval --match-labels`."""
    import dataclasses

    from sfcn_core.evaluate import matched_names

    return matched_names([dataclasses.replace(s, category=category) for s in shapes], models)[category]


def report(name: str, rows, n_strokes: int, note: str) -> None:
    if not rows:
        print(f"{name}: no shapes")
        return
    accuracy = np.array([r[0] for r in rows])  # (S, n_strokes + 1)
    shown = [k for k in (0, 1, 3, 5) if k <= n_strokes]
    reach = [strokes_to(r[0], TARGET) for r in rows]
    seconds = [s for r in rows for s in r[1]]
    print(f"{name}: {len(rows)} shapes ({note})")
    print("  mean area-weighted accuracy after " + ", ".join(f"{k} strokes {accuracy[:, k].mean():.4f}"
                                                              for k in shown))
    print(f"  strokes to {TARGET}: mean {np.mean(reach):.2f} ({n_strokes + 1} if never; "
          f"{sum(r > n_strokes for r in reach)} never)")
    if seconds:
        print(f"  refine per stroke: median {1000 * np.median(seconds):.1f} ms, max {1000 * max(seconds):.1f} ms "
              f"over {len(seconds)} strokes")


def speed(models, sizes, n_strokes) -> None:
    """Median refine time of the simulated strokes on a mesh subdivided to about each size (`SPEED_MESHES`;
    another size: the nearest one's mesh, subdivided until it has at least half as many faces)."""
    for size in sizes:
        path, category = SPEED_MESHES[min(SPEED_MESHES, key=lambda k: abs(np.log(k / size)))]
        mesh = load_mesh(path)
        truth_file = read_labels(path.with_name(path.stem + "_labels.txt"), mesh)
        seg = segment(mesh, models, category=category)
        truth = evaluate.truth_ids(truth_file.labels, truth_file.names, seg.label_names, category)
        fine, p, t = seg.prepared.mesh, seg.probabilities, truth
        while fine.n_faces * 2 < size or fine is seg.prepared.mesh:  # children of face i: i, F + i, 2F + i, 3F + i
            fine, p, t = subdivide(fine), np.tile(p, (4, 1)), np.tile(t, 4)
        started = time.perf_counter()
        Corrector(fine, p, seg.label_costs)
        build = time.perf_counter() - started
        accuracy, seconds, plain_seconds = correct(fine, p, seg.label_costs, t, seg.smoothness, n_strokes)
        print(f"speed at {fine.n_faces} faces ({category} {path.name} subdivided): Corrector {1000 * build:.0f} ms, "
              f"its first (stroke-free, cached) cut {1000 * plain_seconds:.0f} ms; "
              f"refine per stroke median {1000 * np.median(seconds):.1f} ms, max {1000 * max(seconds):.1f} ms "
              f"({len(seconds)} strokes; accuracy {accuracy[0]:.4f} -> {accuracy[-1]:.4f})")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--per-category", type=int, default=2, help="PSB shapes a category (default 2)")
    parser.add_argument("--categories", nargs="*", help="PSB categories (default: all)")
    parser.add_argument("--human-other", type=int, default=12,
                        help="SCAPE/FAUST humans the model never saw (default 12; 0: none)")
    parser.add_argument("--coseg", type=int, default=10, metavar="N",
                        help="N COSEG chairs and N vases, never seen by the model (default 10; 0: none), their "
                             "label names mapped to the model's on 5 other shapes of each set")
    parser.add_argument("--strokes", type=int, default=5)
    parser.add_argument("--hard-only", action="store_true",
                        help="the baseline: strokes as hard constraints in the cut only, without the spread")
    parser.add_argument("--sizes", type=int, nargs="*", default=[20_000, 200_000],
                        help="face counts for the speed figures (default 20000 200000)")
    parser.add_argument("--models", nargs="*", default=[], metavar="PATH:FOLD",
                        help="fold models and the fold each holds out (of --folds K, --seed S)")
    parser.add_argument("--folds", type=int, default=4)
    parser.add_argument("--human-halves", metavar="RUNS",
                        help="the folder scripts/train_human_head.sh wrote: its half models on their other halves")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.hard_only:
        CORRECTOR["class"] = HardOnly
        print("baseline: strokes as hard constraints only (--hard-only)")
    started = time.perf_counter()
    bundled = load_models(None)
    if args.models:
        folds = evaluate.fold_shapes(PSB, args.categories, args.folds, args.seed)
        for entry in args.models:
            path, fold = entry.rsplit(":", 1)
            models = load_models([path])
            held_out = first_per_category(folds[int(fold)], args.per_category)
            seen = evaluate.seen_in_training(held_out, PSB, models)
            rows = [run_shape(s, models, args.strokes) for s in held_out]
            report(f"PSB fold {fold} ({Path(path).name})", rows, args.strokes,
                   f"its held-out fold; {len(seen)} of them in its training set by its metadata")
    else:
        shapes = psb_sample(args.per_category, args.categories)
        seen = evaluate.seen_in_training(shapes, PSB, bundled)
        rows = [run_shape(s, bundled, args.strokes) for s in shapes]
        report("PSB sample (bundled model)", rows, args.strokes,
               f"{len(seen)} of them in the bundled model's training set: the 0-stroke accuracy is optimistic")
    if args.human_other:
        rows = [run_shape(s, bundled, args.strokes) for s in human_other_sample(args.human_other)]
        report("SCAPE/FAUST humans (bundled model)", rows, args.strokes, "never seen by the model")
    if args.human_halves:
        runs = Path(args.human_halves)
        rows = [run_shape(s, load_models([runs / f"half_{h}.safetensors"]), args.strokes)
                for h in (0, 1) for s in datasets.discover(runs / "data" / f"half_{h}_test")]
        report(f"PSB humans, the other half ({runs})", rows, args.strokes,
               "Human heads held out by halves; their trunk saw them")
    for name, category in (("Chairs", "Chair"), ("Vases", "Vase")) if args.coseg else ():
        shapes = datasets.discover(COSEG / name)
        rename = coseg_name_map(shapes[:5], bundled, category)
        pick = np.linspace(5, len(shapes) - 1, args.coseg).round().astype(int)
        rows = [run_shape(shapes[i], bundled, args.strokes, category, rename) for i in pick]
        mapping = ", ".join(f"{k}->{v}" for k, v in sorted(rename.items()))
        report(f"COSEG {name} as PSB {category} (bundled model)", rows, args.strokes,
               f"never seen by the model; names mapped on 5 other shapes: {mapping}")
    if args.sizes:
        speed(bundled, args.sizes, args.strokes)
    print(f"total {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
