"""Candidate shape descriptors for the automatic category, compared offline: nothing bundled is changed.

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python bench/bench_category_descriptors.py [--every 6]
        [--save D.npz | --load D.npz]

The bundled indexes hold the area-weighted mean of the work-mesh channels (`category.shape_descriptor`).
Candidates here, each built into a psb19 index and a COSEG index holding psb19's as others, exactly as
scripts/index_categories.py builds them, then scored by `category.joint_choice`:

  mean           the bundled descriptor;
  mean+spread    the mean and the area-weighted standard deviation of every channel;
  +copies        the index also holds each PSB shape decimated to 1,000 triangles (COSEG's resolution)
                 under its category;
  mean+spread-curvature, mean+spread-agd-sdf   the spread of some channels only (all but the curvature
                 ones; AGD's and the shape diameter's);
  mean-curvature(+copies)   the mean of every channel but the four curvature ones (with the copies);
  mean-gaussian  the mean of every channel but the two Gaussian curvature ones.

The default runs the first four.

Per candidate and set, the joint choice's top-1, the share confident and wrong, the share not confident
and psb19's own top-1. PSB shapes are scored leave-one-out (the shape and its decimated copy taken out of
both indexes, each calibrated again), every ``--every``-th COSEG shape of each set likewise, the PSB
variants of `category_sets` (one shape per category, six kinds) without their original and its copy, the
SCAPE/FAUST humans and the primitives as they are. With copies, `category.calibrate`'s leave-one-out still
sees each shape's own copy, so its fit distance shrinks and more meshes are called not confident: read
that column as a caveat, not a result. Descriptors of 1,400 meshes are computed first (minutes from a
warm cache); ``--save`` keeps them for ``--load``.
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
from bench_category_models import without_rows  # noqa: E402

from sfcn_core import category  # noqa: E402
from sfcn_core.models import LoadedModel  # noqa: E402
from sfcn_core.pipeline import load_models, network_input, prep_settings_for  # noqa: E402
from sfcn_core.prepare import prepare_mesh  # noqa: E402

MODELS = ROOT / "resources" / "models"
COPY_FACES = 1000
CANDIDATES = ("mean", "mean+spread", "mean+copies", "mean+spread+copies", "mean+spread-curvature",
              "mean+spread-agd-sdf", "mean-curvature", "mean-curvature+copies", "mean-gaussian")
SPREAD_OF = {"mean+spread-curvature": lambda name: "curvature" not in name,  # the spread of these channels only
             "mean+spread-agd-sdf": lambda name: name in ("agd", "sdf_log", "sdf_scaled")}
MEAN_OF = {"mean-curvature": lambda name: "curvature" not in name,  # the mean of these channels only
           "mean-curvature+copies": lambda name: "curvature" not in name,
           "mean-gaussian": lambda name: "gaussian" not in name}


def moments(cases, model, settings, label: str) -> dict[str, np.ndarray]:
    """{"name", "expected", "mean" (N, C), "spread" (N, C)}: the area-weighted mean and standard deviation
    of the network's input channels on each case's work mesh."""
    rows = {"name": [], "expected": [], "mean": [], "spread": []}
    started = time.perf_counter()
    for case in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the preparation's repair notes
            prepared = prepare_mesh(case.load(), settings)
        x = network_input(prepared, model).astype(np.float64)
        w = prepared.work_mesh.face_areas / prepared.work_mesh.face_areas.sum()
        mean = category.shape_descriptor(x, w)
        rows["name"].append(case.name)
        rows["expected"].append(case.expected or "")
        rows["mean"].append(mean)
        rows["spread"].append(np.sqrt(np.maximum(w @ (x - mean) ** 2, 0.0)))
    print(f"{label}: {len(cases)} meshes in {time.perf_counter() - started:.0f} s", flush=True)
    return {k: np.asarray(v) for k, v in rows.items()}


def all_moments(model) -> dict[str, dict[str, np.ndarray]]:
    settings = prep_settings_for(model)
    psb = sets.psb()
    copies = [sets.Case(c.name, lambda c=c: sets.decimated(c.load(), COPY_FACES), c.expected) for c in psb]
    return {"psb": moments(psb, model, settings, "PSB"),
            "copies": moments(copies, model, settings, f"PSB decimated to {COPY_FACES}"),
            "coseg": moments([c for s in ("Aliens", "Chairs", "Vases") for c in sets.coseg(s, s)], model, settings,
                             "COSEG"),
            "others": moments(sets.variants(1) + sets.human(10) + sets.none(), model, settings,
                              "PSB variants, humans, primitives")}


def descriptors(group: dict[str, np.ndarray], spread, mean=None) -> np.ndarray:
    """(N, D): the means of the channels ``mean`` (C,) bool selects (None: all), then the spread of those
    ``spread`` selects (None: no spread)."""
    means = group["mean"] if mean is None else group["mean"][:, mean]
    d = means if spread is None else np.concatenate([means, group["spread"][:, spread]], axis=1)
    return np.round(d, 6)  # as `category.build_index` stores them, so that rows compare equal


def evaluate(name: str, data: dict, psb19: LoadedModel, coseg: LoadedModel, every: int) -> list[str]:
    channels = psb19.metadata["input_channels"]
    keep = SPREAD_OF.get(name, lambda _: True)
    spread = np.array([keep(c) for c in channels]) if "spread" in name else None
    mean = np.array([MEAN_OF[name](c) for c in channels]) if name in MEAN_OF else None
    copies = "copies" in name
    d = {k: descriptors(g, spread, mean) for k, g in data.items()}
    psb_names = list(data["psb"]["name"])
    psb_rows = np.concatenate([d["psb"], d["copies"]]) if copies else d["psb"]
    psb_cats = list(data["psb"]["expected"]) * (2 if copies else 1)
    psb_index = category.build_index(psb_rows, psb_cats)
    coseg_index = category.with_others(category.build_index(d["coseg"], list(data["coseg"]["expected"])),
                                       psb_index, list(coseg.categories))
    models = [LoadedModel(weights=m.weights, metadata={**m.metadata, "category_index": index}, path=m.path)
              for m, index in ((psb19, psb_index), (coseg, coseg_index))]

    def own_rows(shape: str) -> list:
        k = psb_names.index(shape)
        return [d["psb"][k]] + ([d["copies"][k]] if copies else [])

    cases = {"psb_loo": [(d["psb"][k], c, own_rows(n)) for k, (n, c) in
                         enumerate(zip(psb_names, data["psb"]["expected"]))]}
    for which in ("Aliens", "Chairs", "Vases"):
        at = np.flatnonzero(data["coseg"]["expected"] == which)[::every]
        cases[f"coseg_{which}"] = [(d["coseg"][k], which, [d["coseg"][k]]) for k in at]
    others = data["others"]
    for label, keep in (("psb_variants", lambda n: "~" in n), ("human_other", lambda n: n.startswith("human_other")),
                        ("fits_none", lambda n: "~" not in n and not n.startswith("human_other"))):
        cases[label] = [(d["others"][k], e or None, own_rows(n.split("~")[0]) if "~" in n else [])
                        for k, (n, e) in enumerate(zip(others["name"], others["expected"])) if keep(n)]
    lines = []
    for label, group in cases.items():
        got = []
        for descriptor, expected, rows in group:
            reduced = models
            for row in rows:
                reduced = [without_rows(m, row) for m in reduced]
            # a descriptor as the features of one face: `category_scores` of an index, the model's own categories
            choices = [category.category_scores(m, descriptor[None], np.ones(1), None, None) for m in reduced]
            _, joint = category.joint_choice(reduced, choices)
            got.append((expected, joint.category, joint.confident, choices[0].category))
        labelled = group[0][1] is not None
        right = np.mean([e == c for e, c, _, _ in got]) if labelled else float("nan")
        alone = np.mean([e == a for e, _, _, a in got]) if labelled else float("nan")
        wrong = np.mean([f and e != c for e, c, f, _ in got])
        unsure = np.mean([not f for _, _, f, _ in got])
        lines.append(f"{name:22s} {label:14s} {len(got):4d}  {right:6.3f}  {wrong:6.2f}  {unsure:6.2f}  {alone:6.3f}")
        print(lines[-1], flush=True)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=6, help="score every N-th COSEG shape of each set (default 6)")
    parser.add_argument("--save", help="write the computed descriptors here (.npz)")
    parser.add_argument("--load", help="read the descriptors from a --save file instead of computing them")
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES[:4]), choices=CANDIDATES)
    args = parser.parse_args()
    psb19, coseg = load_models([str(MODELS / "psb19.safetensors"), str(MODELS / "coseg.safetensors")])
    if args.load:
        flat = np.load(args.load)
        data = {g: {k: flat[f"{g}.{k}"] for k in ("name", "expected", "mean", "spread")}
                for g in ("psb", "copies", "coseg", "others")}
    else:
        data = all_moments(psb19)
        if args.save:
            np.savez(args.save, **{f"{g}.{k}": v for g, rows in data.items() for k, v in rows.items()})
    header = f"{'candidate':22s} {'set':14s} {'n':>4s}  {'top-1':>6s}  {'c&wrong':>6s}  {'not c':>6s}  {'psb19':>6s}"
    lines = [header]
    print(header, flush=True)
    for name in args.candidates:
        lines += evaluate(name, data, psb19, coseg, args.every)
    print()
    print("\n".join(lines))


if __name__ == "__main__":
    main()
