"""The automatic category on meshes unlike the training shapes: accuracy and confidence per set
(`category_sets`: PSB left out one at a time, PSB variants, SCAPE/FAUST humans, COSEG chairs and vases,
COSEG aliens and primitives that fit no PSB category), for the classifier of `sfcn_core.category` and for
the rule before it (1-NN on the same descriptor, scores 1 / distance, no confidence).

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python bench/bench_category.py [--n 10] [--all-variants] [--all]
        [--model M] [--verbose]

Per set: top-1 accuracy, mean top score and, for the classifier, the share confident, confident and right,
confident and wrong; for the sets that fit none, the share not confident. PSB is scored by leave-one-out on
the model's index (each shape's descriptor against the index without it, calibrated again), so no mesh is
read for it; the PSB variants against the index without their original shape; every other mesh is
prepared as `pipeline.segment` prepares it (no forward pass: the choice reads only the network's input
features). The default takes 10 meshes of each set spread over it and varies one shape of six
categories; ``--all`` takes every mesh.
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import category_sets as sets  # noqa: E402

from sfcn_core import category  # noqa: E402
from sfcn_core.pipeline import load_models, network_input, prep_settings_for  # noqa: E402
from sfcn_core.prepare import prepare_mesh  # noqa: E402

VARIANT_SAMPLE = ("Airplane", "Chair", "Cup", "FourLeg", "Human", "Vase")  # the default run's PSB shapes to vary


def old_scores(index: dict, descriptor) -> dict[str, float]:
    """The rule before this classifier: each category's nearest training shape, score ~ 1 / distance."""
    mean, std = np.asarray(index["mean"]), np.asarray(index["std"])
    d = np.sqrt(((((np.asarray(index["descriptors"]) - mean) / std) - (descriptor - mean) / std) ** 2).sum(axis=1))
    nearest: dict[str, float] = {}
    for c, v in zip(index["categories"], d):
        nearest[c] = min(nearest.get(c, np.inf), float(v))
    inverse = {c: 1.0 / (v + 1e-9) for c, v in nearest.items()}
    total = sum(inverse.values())
    return {c: v / total for c, v in inverse.items()}


def trained_shapes(model) -> list[str]:
    """The index's shapes as "Category/id" in the index's order (its training and validation shapes, an
    ensemble's members in turn: as `sfcn train` and scripts/index_categories.py write it), or [] where the
    metadata does not say."""
    meta = model.metadata
    trainings = [m["training"] for m in meta.get("ensemble", [])] or [meta.get("training", {})]
    paths = list(dict.fromkeys(p for t in trainings for p in t.get("train_shapes", []) + t.get("val_shapes", [])))
    index = meta["category_index"]
    if len(paths) != len(index["categories"]) or any(p.split("/")[0] != c for p, c in zip(paths, index["categories"])):
        return []
    return [p.rsplit(".", 1)[0] for p in paths]


def prepare_case(case, settings):
    """A test case's mesh prepared with ``settings`` (the `PreparedMesh`; repair notes silenced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the preparation's repair notes
        return prepare_mesh(case.load(), settings)


def prepared_descriptor(prepared, model) -> np.ndarray:
    """The category descriptor of a prepared mesh, as ``model`` reads it."""
    return category.shape_descriptor(network_input(prepared, model), prepared.work_mesh.face_areas)


def case_descriptor(case, model, settings) -> np.ndarray:
    """The category descriptor of a test case's mesh, prepared with ``settings``."""
    return prepared_descriptor(prepare_case(case, settings), model)


def without(index: dict, k: int) -> dict:
    """The index without its shape k (a new object: calibrated again)."""
    return {**index, "descriptors": [d for i, d in enumerate(index["descriptors"]) if i != k],
            "categories": [c for i, c in enumerate(index["categories"]) if i != k]}


def row(name: str, expected: list, old: list[dict], new: list[category.CategoryChoice], seconds: float) -> str:
    expected = np.array([e or "" for e in expected])
    old_pred = np.array([max(s, key=s.get) for s in old])
    new_pred = np.array([c.category for c in new])
    confident = np.array([c.confident for c in new])
    old_top = np.mean([max(s.values()) for s in old])
    new_top = np.mean([max(c.scores.values()) for c in new])
    fits = expected != ""
    if fits.any():
        right = new_pred == expected
        return (f"{name:12s} {len(new):4d}  {np.mean(old_pred[fits] == expected[fits]):6.2f} {old_top:6.2f}   "
                f"{np.mean(right[fits]):6.2f} {new_top:6.2f} {confident[fits].mean():6.2f} "
                f"{(confident & right)[fits].mean():6.2f} {(confident & ~right)[fits].mean():6.2f}        -  "
                f"{seconds:6.0f}")
    return (f"{name:12s} {len(new):4d}       - {old_top:6.2f}        - {new_top:6.2f} {confident.mean():6.2f}"
            f"      -      - {(~confident).mean():8.2f}  {seconds:6.0f}")


def psb_leave_one_out(index: dict) -> tuple[list, list, list]:
    expected, old, new = [], [], []
    n = len(index["categories"])
    for k in range(n):
        rest = without(index, k)
        descriptor = np.asarray(index["descriptors"][k])
        expected.append(index["categories"][k])
        old.append(old_scores(rest, descriptor))
        new.append(category.judge(rest, descriptor))
    return expected, old, new


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="every mesh of every set (default: a sample)")
    parser.add_argument("--n", type=int, default=10, help="meshes per set of the sample (default 10)")
    parser.add_argument("--all-variants", action="store_true",
                        help="vary one shape of every category (default: of six)")
    parser.add_argument("--model", help="model file (default: the bundled model)")
    parser.add_argument("--verbose", action="store_true", help="one line per mesh")
    args = parser.parse_args()
    model = load_models([args.model] if args.model else None)[0]
    index = model.metadata["category_index"]
    settings = prep_settings_for(model)
    n = None if args.all else args.n
    groups = {
        "human_other": sets.human(n),
        "coseg_chairs": sets.coseg("Chairs", "Chair", n),
        "coseg_vases": sets.coseg("Vases", "Vase", n),
        "psb_variants": [c for c in sets.variants(1) if args.all or args.all_variants or c.expected in VARIANT_SAMPLE],
        "coseg_aliens": sets.coseg("Aliens", None, n),
        "fits_none": sets.none(),
    }
    indexed = trained_shapes(model)
    calibration = category.calibrate(index)
    print(f"model {model.path}: {len(index['categories'])} indexed shapes; temperature "
          f"{calibration.temperature:.3f}, max distance {calibration.max_distance:.2f}, min probability "
          f"{calibration.min_probability:.2f}")
    header = (f"{'set':12s} {'n':>4s}  {'before':>6s} {'top':>6s}   {'acc':>6s} {'top':>6s} {'conf':>6s} "
              f"{'c&right':>6s} {'c&wrong':>6s} {'not conf':>8s}  {'s':>6s}")
    lines = [header]
    started = time.perf_counter()
    expected, old, new = psb_leave_one_out(index)
    lines.append(row("psb_loo", expected, old, new, time.perf_counter() - started))
    print(lines[-1], flush=True)
    for name, cases in groups.items():
        started = time.perf_counter()
        old, new = [], []
        for case in cases:
            descriptor = case_descriptor(case, model, settings)
            # a variant of an indexed shape is scored without that shape (else it finds its own original)
            base = case.name.split("~")[0] if "~" in case.name else None
            scored = without(index, indexed.index(base)) if base in indexed else index
            if base is not None and base not in indexed:
                print(f"  {case.name}: its shape is not found in the index: scored with it", flush=True)
            old.append(old_scores(scored, descriptor))
            new.append(category.judge(scored, descriptor))
            if args.verbose:
                top = ", ".join(f"{c} {v:.2f}" for c, v in sorted(new[-1].scores.items(), key=lambda cv: -cv[1])[:3])
                print(f"  {case.name}: {new[-1].category} ({top}) confident {new[-1].confident} distance "
                      f"{new[-1].distance:.1f}; before {max(old[-1], key=old[-1].get)}", flush=True)
        lines.append(row(name, [c.expected for c in cases], old, new, time.perf_counter() - started))
        print(lines[-1], flush=True)
    print()
    print("\n".join(lines))


if __name__ == "__main__":
    main()
