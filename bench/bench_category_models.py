"""The automatic category over several models, as `sfcn segment` makes it with every bundled model
(`category.category_scores` per model, then `category.joint_choice`): psb19 beside a COSEG model whose
index holds psb19's shapes as others (scripts/index_categories.py --others-from).

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python bench/bench_category_models.py COSEG_MODEL
        [--psb resources/models/psb19.safetensors] [--every 3] [--variants] [--verbose]

Per set: top-1 accuracy and the share confident, confident and right, confident and wrong (for the sets
that fit neither model, the share not confident), with psb19 alone, with the rule before `joint_choice`
(each model's best score, the highest wins), with `joint_choice` over both models, and with `joint_choice`
over the models that `category.admits` the mesh (what `pipeline.segment` does: the COSEG model, whose own
shapes were all subdivided, is no candidate for a mesh the preparation did not subdivide). Indexed shapes are scored
leave-one-out: the shape is taken out of every index that holds it (a PSB shape out of psb19's and out of
the COSEG model's others; a COSEG shape, and any identical copy of it, out of the COSEG index) and each
index is calibrated again, so no mesh is read for them. PSB: all 304; COSEG: every ``--every``-th shape
of each set. human_other (10 SCAPE/FAUST humans), the primitives and, with ``--variants``, the PSB
variants of `category_sets` (each scored without its original) are prepared as `pipeline.segment`
prepares them.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import category_sets as sets  # noqa: E402
from bench_category import prepare_case, prepared_descriptor, trained_shapes  # noqa: E402

from sfcn_core import category  # noqa: E402
from sfcn_core.models import LoadedModel  # noqa: E402
from sfcn_core.pipeline import load_models, prep_settings_for  # noqa: E402

PSB19 = ROOT / "resources" / "models" / "psb19.safetensors"
RULES = ("psb19 alone", "before", "joint_choice", "admits+joint")


def without_rows(model: LoadedModel, descriptor) -> LoadedModel:
    """The model with every row of its index equal to ``descriptor`` taken out (a new index object:
    calibrated again when judged); the model itself where it has none."""
    if descriptor is None:
        return model
    index = model.metadata["category_index"]
    rows = np.asarray(index["descriptors"])
    keep = ~np.all(np.abs(rows - np.asarray(descriptor)) < 1e-9, axis=1)
    if keep.all():
        return model
    reduced = {**index, "descriptors": [d for d, k in zip(index["descriptors"], keep) if k],
               "categories": [c for c, k in zip(index["categories"], keep) if k]}
    return LoadedModel(weights=model.weights, metadata={**model.metadata, "category_index": reduced}, path=model.path)


def choose(models: list[LoadedModel], descriptor, subdivided: bool) -> dict[str, tuple[str, bool]]:
    """{rule: (category, confident)} for one descriptor (C,) of a mesh the preparation did or did not
    subdivide, with ``models`` = [psb19, coseg]."""
    d, ones = np.asarray(descriptor)[None], np.ones(1)
    choices = [category.category_scores(m, d, ones, None, None) for m in models]
    _, joint = category.joint_choice(models, choices)
    kept = [k for k, m in enumerate(models) if category.admits(m, subdivided)] or list(range(len(models)))
    _, admitted = category.joint_choice([models[k] for k in kept], [choices[k] for k in kept])
    before = max(choices, key=lambda c: max(c.scores.values()))  # the rule before joint_choice
    return {"psb19 alone": (choices[0].category, choices[0].confident),
            "before": (before.category, before.confident), "joint_choice": (joint.category, joint.confident),
            "admits+joint": (admitted.category, admitted.confident)}


def prepared_case(case, model, settings) -> tuple[np.ndarray, bool]:
    """(the category descriptor, whether the preparation subdivided the mesh) of a test case's mesh."""
    prepared = prepare_case(case, settings)
    return prepared_descriptor(prepared, model), prepared.subdivided


def row(name: str, rule: str, expected: list, got: list[tuple[str, bool]]) -> str:
    cats = np.array([c for c, _ in got])
    confident = np.array([f for _, f in got])
    if expected[0] is None:
        return f"{name:14s} {rule:13s} {len(got):4d}       -      -       -       -   {(~confident).mean():8.2f}"
    right = cats == np.array(expected)
    return (f"{name:14s} {rule:13s} {len(got):4d}  {right.mean():6.3f} {confident.mean():6.2f} "
            f"{(confident & right).mean():7.2f} {(confident & ~right).mean():7.2f}          -")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("coseg", help="the COSEG model file (its index with psb19's shapes as others)")
    parser.add_argument("--psb", default=str(PSB19), help="the PSB model (default: the bundled psb19)")
    parser.add_argument("--every", type=int, default=3, help="score every N-th COSEG shape of each set (default 3)")
    parser.add_argument("--variants", action="store_true", help="also the PSB variants (one shape per category)")
    parser.add_argument("--verbose", action="store_true", help="the wrong choices of joint_choice, one per line")
    args = parser.parse_args()
    psb, coseg = load_models([args.psb, args.coseg])
    coseg_own = set(coseg.categories)
    index = coseg.metadata["category_index"]
    print(f"models {psb.path} ({len(psb.metadata['category_index']['categories'])} indexed shapes), {coseg.path} "
          f"({len(index['categories'])}, others {len(index.get('others', []))}); arbiter: "
          f"{category.arbiter([psb, coseg])}", flush=True)

    indexed = trained_shapes(psb)
    settings = prep_settings_for(psb)
    # whether the preparation subdivides each indexed PSB shape (the COSEG index says so of all its own)
    subdivided_of = {c.name: prepared_case(c, psb, settings)[1] for c in sets.psb() if c.name in set(indexed)}
    if not indexed or len(subdivided_of) != len(set(indexed)):
        raise SystemExit("the PSB index's shapes are not the development set's")
    cases: dict[str, list] = {"psb_loo": [
        (d, c, d, subdivided_of[name]) for d, c, name in zip(
            psb.metadata["category_index"]["descriptors"], psb.metadata["category_index"]["categories"], indexed)]}
    for which in sorted(coseg_own):
        rows = [d for d, c in zip(index["descriptors"], index["categories"]) if c == which]
        cases[f"coseg_{which}"] = [(d, which, d, bool(index.get("subdivided"))) for d in rows[::args.every]]
    meshes = {"human_other": sets.human(10), "fits_none": sets.none()}
    if args.variants:
        meshes["psb_variants"] = sets.variants(1)
    for name, group in meshes.items():
        cases[name] = []
        for case in group:
            d, subdivided = prepared_case(case, psb, settings)
            base = case.name.split("~")[0] if "~" in case.name else None
            original = psb.metadata["category_index"]["descriptors"][indexed.index(base)] if base in indexed else None
            cases[name].append((d, case.expected, original, subdivided))

    header = (f"{'set':14s} {'rule':13s} {'n':>4s}  {'top-1':>6s} {'conf':>6s} {'c&right':>7s} {'c&wrong':>7s} "
              f"{'not conf':>8s}")
    lines = [header]
    for name, group in cases.items():
        started = time.perf_counter()
        got = {rule: [] for rule in RULES}
        for descriptor, expected, own, subdivided in group:
            result = choose([without_rows(psb, own), without_rows(coseg, own)], descriptor, subdivided)
            for rule in RULES:
                got[rule].append(result[rule])
            if args.verbose and result["admits+joint"][0] != expected:
                print(f"  {name}: expected {expected}, admits+joint {result['admits+joint']}"
                      f"{' (subdivided)' if subdivided else ''}", flush=True)
        expected = [e for _, e, _, _ in group]
        for rule in RULES:
            lines.append(row(name, rule, expected, got[rule]))
            print(lines[-1], flush=True)
        print(f"  ({time.perf_counter() - started:.0f} s)", flush=True)
    print()
    print("\n".join(lines))


if __name__ == "__main__":
    main()
