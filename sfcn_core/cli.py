"""The `sfcn` command line: features, segment, train, eval, demo.

Each subcommand is a pair `_add_<name>(subparsers)` / `_run_<name>(args) -> int`. Errors the user can fix
(a bad mesh, model or label file) are printed as one line on stderr and exit with status 2; no traceback.
"""
from __future__ import annotations

import argparse
import sys


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


# -- features ----------------------------------------------------------------------------------
def _add_features(sub) -> None:
    p = sub.add_parser("features", help="compute per-face features (AGD, shape context, spin image)")
    p.set_defaults(run=_run_features)


def _run_features(args) -> int:
    raise UserError("sfcn features: not implemented yet")


# -- segment -----------------------------------------------------------------------------------
def _add_segment(sub) -> None:
    p = sub.add_parser("segment", help="segment a mesh and write a labelled PLY")
    p.set_defaults(run=_run_segment)


def _run_segment(args) -> int:
    raise UserError("sfcn segment: not implemented yet")


# -- train -------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train an SFCN model on a labelled dataset folder")
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    raise UserError("sfcn train: not implemented yet")


# -- eval --------------------------------------------------------------------------------------
def _add_eval(sub) -> None:
    p = sub.add_parser("eval", help="evaluate models on a labelled dataset folder")
    p.set_defaults(run=_run_eval)


def _run_eval(args) -> int:
    raise UserError("sfcn eval: not implemented yet")


# -- demo (the headless job of `make run`) -----------------------------------------------------
def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="segment a mesh headlessly: labelled PLY and an off-screen render")
    p.add_argument("mesh")
    p.add_argument("--out", default="out")
    p.set_defaults(run=_run_demo)


def _run_demo(args) -> int:
    raise UserError("sfcn demo: not implemented yet")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sfcn", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_features, _add_segment, _add_train, _add_eval, _add_demo):
        add(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from .mesh import MeshError

    try:
        return int(args.run(args) or 0)
    except (UserError, MeshError) as exc:
        print(f"sfcn: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sfcn: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
