"""Check that a model made by fine-tuning some categories' heads (`sfcn finetune --categories`) leaves every
other category as it was: every stored tensor but those categories' heads is bitwise the original's, and
`sfcn segment`'s labels and probabilities on one PSB shape of each other category are the original's.

    SFCN_CACHE_DIR=/work/.sfcn_cache .venv/bin/python scripts/check_heads_unchanged.py CANDIDATE \
        [--original resources/models/psb19.safetensors] [--changed Human]

Prints the tensors that differ, then per category the faces whose label differs and the largest probability
difference; exits 1 where anything outside the changed categories differs.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sfcn_core import datasets  # noqa: E402
from sfcn_core.models import load_model  # noqa: E402
from sfcn_core.pipeline import segment  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

PSB = ROOT.parent / "shared" / "data" / "psb"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("candidate")
    ap.add_argument("--original", default=str(ROOT / "resources" / "models" / "psb19.safetensors"))
    ap.add_argument("--changed", nargs="+", default=["Human"])
    args = ap.parse_args(argv)
    old, new = load_model(args.original), load_model(args.candidate)
    heads = new.metadata["architecture"].get("head_categories") or []
    changed_idx = {heads.index(c) for c in args.changed if c in heads}
    a, b = load_file(args.original), load_file(args.candidate)
    bad = 0
    if set(a) != set(b):
        print("tensor names differ:", sorted(set(a) ^ set(b)))
        bad += 1
    differ = [k for k in sorted(set(a) & set(b)) if not np.array_equal(a[k], b[k])]
    expected = [k for k in differ if any(f"heads.{i}." in k for i in changed_idx)]
    print(f"{len(differ)} of {len(a)} tensors differ, {len(expected)} of them in the heads of "
          f"{', '.join(args.changed)}")
    for k in differ:
        if k not in expected:
            print("  unexpected:", k)
            bad += 1
    for category in sorted(old.categories):
        if category in args.changed:
            continue
        shape = datasets.discover(PSB / category)[0]
        mesh = load_mesh(shape.mesh_path)
        s_old = segment(mesh, [old], category=category)
        s_new = segment(mesh, [new], category=category)
        n = int((s_old.labels != s_new.labels).sum())
        dp = float(np.abs(s_old.probabilities - s_new.probabilities).max())
        print(f"{category:10s} {shape.shape_id:>4s} {mesh.n_faces:6d} faces: {n} labels differ, "
              f"largest probability difference {dp:.2g}")
        bad += n > 0 or dp > 0
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
