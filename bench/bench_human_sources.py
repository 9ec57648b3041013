"""Humans across sources (issue #19, item 1): per source, the Human head's accuracy and what it confuses.

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python bench/bench_human_sources.py \
        [--model NAME=PATH ...] [--sources scape faust psb] [--smoothness S ...]

Sources: ``scape`` (71) and ``faust`` (100) humans of ../shared/data/human_other/Human (1,500 faces, PSB
Human label names), ``psb`` the 16 humans of ../shared/data/psb/Human (the bundled model's training shapes:
its figures there are training figures). Each shape is segmented with its category given (Human, so the
Human head runs), as `sfcn eval` does (`evaluate.score_shape`).

Printed per model and source: the mean over shapes of the area-weighted and per-face accuracy, from the
network and after the graph cut (`sfcn eval`'s four figures); the share of the labelled area after the cut
that is wrong, split into errors along a limb's chain (a part named its neighbour in the chain torso - upper -
lower - hand/foot, or head - torso: boundaries placed elsewhere), arm <-> leg (an arm part named a leg part or
back: the same place on the other limb), head/hand <-> foot (extremities swapped) and other; the largest
entries of the area-weighted confusion matrix after the cut; for FAUST (10 people x 10 poses, tr_reg_<10 p +
q>) the accuracy after the cut per pose q; the shapes whose head lost half its area after the cut (named
something else: the upper body taken for a lower one). ``--smoothness``: also the accuracy after the cut at
these smoothness values (the model's own is the first row).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sfcn_core import datasets, metrics  # noqa: E402
from sfcn_core.evaluate import score_shape  # noqa: E402
from sfcn_core.models import load_model  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
ARM = {"upperarm", "lowerarm", "hand"}
LEG = {"upperleg", "lowerleg", "foot"}
CHAIN = {frozenset(p) for p in [("torso", "upperarm"), ("upperarm", "lowerarm"), ("lowerarm", "hand"),
                                 ("torso", "upperleg"), ("upperleg", "lowerleg"), ("lowerleg", "foot"),
                                 ("head", "torso")]}
EXTREMITY = {frozenset(p) for p in [("head", "foot"), ("hand", "foot"), ("head", "hand")]}


def source_shapes(source: str) -> list[datasets.Shape]:
    if source == "psb":
        return datasets.discover(DATA / "psb" / "Human")
    return [s for s in datasets.discover(DATA / "human_other") if s.shape_id.startswith(source + "__")]


def kind(truth: str, predicted: str) -> str:
    pair = frozenset((truth, predicted))
    if pair in CHAIN:
        return "chain"
    if (truth in ARM and predicted in LEG) or (truth in LEG and predicted in ARM):
        return "arm<->leg"
    if pair in EXTREMITY:
        return "extremity"
    return "other"


def run(model, shapes, smoothness: list[float]) -> dict:
    rows, confusion, pose, headless = [], None, {}, []
    names = None
    extra = {s: [] for s in smoothness}
    for shape in shapes:
        row, labels = score_shape(shape, [model])
        area = load_mesh(shape.mesh_path).face_areas  # the triangles score_shape labels
        names = [n.split("/")[-1] for n in labels.label_names]
        n = len(names)
        c = metrics.confusion_matrix(labels.refined, labels.truth, n + 1, weights=area)
        confusion = c if confusion is None else confusion + c
        rows.append(row)
        if "head" in names:
            h = names.index("head")
            if c[h, h] < 0.5 * c[h].sum():
                headless.append(shape.shape_id)
        if shape.shape_id.startswith("faust__"):
            pose.setdefault(int(shape.shape_id[-3:]) % 10, []).append(row["accuracy_graphcut"])
        for s in smoothness:
            extra[s].append(score_shape(shape, [model], smoothness=s)[0]["accuracy_graphcut"])
    means = {k: float(np.mean([r[k] for r in rows])) for k in
             ("accuracy", "accuracy_graphcut", "face_accuracy", "face_accuracy_graphcut")}
    return {"means": means, "confusion": confusion, "names": names, "pose": pose, "headless": headless,
            "smoothness": {s: float(np.mean(v)) for s, v in extra.items()}, "n": len(rows)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", nargs="+", default=[f"bundled={ROOT / 'resources/models/psb19.safetensors'}"],
                    metavar="NAME=PATH")
    ap.add_argument("--sources", nargs="+", default=["scape", "faust", "psb"], choices=["scape", "faust", "psb"])
    ap.add_argument("--smoothness", nargs="*", type=float, default=[])
    args = ap.parse_args(argv)
    for spec in args.model:
        name, path = spec.split("=", 1)
        model = load_model(path)
        for source in args.sources:
            r = run(model, source_shapes(source), args.smoothness)
            m = r["means"]
            print(f"{name:12s} {source:6s} {r['n']:3d} shapes  area {m['accuracy']:.4f} -> cut "
                  f"{m['accuracy_graphcut']:.4f}   per face {m['face_accuracy']:.4f} -> cut "
                  f"{m['face_accuracy_graphcut']:.4f}")
            c, names = r["confusion"], r["names"] + ["(unknown)"]
            total = c.sum()
            wrong = {}
            pairs = []
            for t in range(len(names) - 1):
                for p in range(len(names) - 1):
                    if t != p and c[t, p] > 0:
                        k = kind(names[t], names[p])
                        wrong[k] = wrong.get(k, 0.0) + c[t, p] / total
                        pairs.append((c[t, p] / total, names[t], names[p]))
            print("   wrong area after the cut: " + ", ".join(f"{k} {v:.3f}" for k, v in sorted(wrong.items())))
            top = sorted(pairs, reverse=True)[:6]
            print("   largest: " + ", ".join(f"{t}->{p} {v:.3f}" for v, t, p in top))
            if r["pose"]:
                print("   per FAUST pose: " + " ".join(f"{q}:{np.mean(v):.3f}" for q, v in sorted(r["pose"].items())))
            print(f"   head lost on {len(r['headless'])} shapes: {' '.join(r['headless'])}")
            for s, v in r["smoothness"].items():
                print(f"   smoothness {s:g}: after the cut {v:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
