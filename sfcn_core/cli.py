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
    p = sub.add_parser(
        "features",
        help="compute per-face features (AGD, shape context, spin image)",
        description="Compute the 95 per-face feature channels of meshes into the shared cache, and write them "
        "as .npz (features (faces, 95) float32 in the file's face order, channels (95,) names) with -o.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="mesh files or folders (searched recursively)")
    p.add_argument("-o", "--out", help="OUT.npz for one mesh, else a folder for <relative path>.npz files")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--exact", action="store_true", help="every vertex as a target (slow; the reference)")
    p.add_argument("--targets", type=int, default=None, help="sampled target vertices (default: the library's)")
    p.set_defaults(run=_run_features)


def _run_features(args) -> int:
    from concurrent.futures import ProcessPoolExecutor
    from pathlib import Path

    from tqdm import tqdm

    from .features import DEFAULT_N_TARGETS, FeatureSettings, features_file_job
    from .mesh import MESH_SUFFIXES

    if args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if args.targets is not None and args.targets < 1:
        raise UserError(f"--targets must be at least 1, got {args.targets}")
    settings = FeatureSettings(n_targets=None if args.exact else (args.targets or DEFAULT_N_TARGETS)).to_dict()

    jobs: list[tuple[Path, Path]] = []  # (mesh file, its name relative to the output folder)
    for given in map(Path, args.paths):
        if given.is_dir():
            found = sorted(
                f for f in given.rglob("*")
                if f.suffix.lower() in MESH_SUFFIXES and f.is_file()
                and not any(part.startswith(".") for part in f.relative_to(given).parts)
            )
            if not found:
                raise UserError(f"{given}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder")
            jobs += [(f, f.relative_to(given).with_suffix(".npz")) for f in found]
        elif given.exists():
            jobs.append((given, Path(given.stem + ".npz")))
        else:
            raise UserError(f"{given}: no such file or folder")

    outputs: list[str | None] = [None] * len(jobs)
    if args.out:
        out = Path(args.out)
        if len(jobs) == 1 and out.suffix.lower() == ".npz":
            outputs = [str(out)]
        else:
            outputs = [str(out / rel) for _, rel in jobs]
            if len(set(outputs)) < len(outputs):
                raise UserError(f"{out}: two meshes would write the same file; give their folder instead")

    failures = 0
    total_faces = 0
    bar = tqdm(total=len(jobs), unit="mesh", desc="features", file=sys.stderr, disable=len(jobs) == 1)
    if args.workers == 1 or len(jobs) == 1:
        results = (features_file_job(str(m), settings, o) for (m, _), o in zip(jobs, outputs))
        pool = None
    else:
        pool = ProcessPoolExecutor(max_workers=min(args.workers, len(jobs)))
        futures = [pool.submit(features_file_job, str(m), settings, o) for (m, _), o in zip(jobs, outputs)]
        results = (f.result() for f in futures)
    try:
        for path, n_faces, seconds, error in results:
            bar.update(1)
            if error is not None:
                failures += 1
                tqdm.write(f"sfcn: error: {error}", file=sys.stderr)
                continue
            total_faces += n_faces
            if len(jobs) == 1:
                print(f"{path}: {n_faces} faces, {seconds:.2f} s")
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    if len(jobs) > 1:
        print(f"{len(jobs) - failures} of {len(jobs)} meshes, {total_faces} faces")
    if failures:
        if len(jobs) == 1:
            return 2
        print(f"sfcn: error: {failures} of {len(jobs)} meshes failed", file=sys.stderr)
        return 2
    return 0


# -- segment -----------------------------------------------------------------------------------
def _add_segment(sub) -> None:
    p = sub.add_parser("segment", help="segment a mesh and write a labelled PLY")
    p.set_defaults(run=_run_segment)


def _run_segment(args) -> int:
    raise UserError("sfcn segment: not implemented yet")


# -- train -------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train an SFCN model on a labelled dataset folder",
        description="Train an SFCN on a labelled dataset folder. Writes DIR/model.safetensors (best "
        "checkpoint), DIR/last.safetensors + optimizer.safetensors + state.json (for --resume) and "
        "DIR/history.jsonl. Several processes: torchrun --nproc_per_node=N -m sfcn_core.cli train ...",
    )
    p.add_argument("dataset", help="dataset folder (PSB <Category>/<id>.off + <id>_labels.txt, COSEG, labelled PLY)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--categories", nargs="+", metavar="C", help="train on these categories only (default: all)")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--width", type=float, default=0.5, help="channel width multiplier (1 = the thesis's 64..1024)")
    p.add_argument("--work-faces", type=int, default=4000, help="simplify training meshes to this many triangles")
    p.add_argument("--folds", type=int, help="k-fold cross-validation: number of folds")
    p.add_argument("--fold", type=int, help="the held-out fold (0..K-1), evaluated each epoch as test accuracy")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue the run in DIR where it stopped")
    p.add_argument("--progress", choices=("bar", "jsonl", "none"), default="bar",
                   help="jsonl: one JSON object per step and epoch on stdout")
    p.add_argument("--no-sort", action="store_true", help="do not sort neighbours in the generating layers")
    p.add_argument("--max-shapes", type=int, help="use at most N shapes (taken round-robin over categories)")
    p.add_argument("--threads", type=int, help="torch threads per process")
    p.add_argument("--val-fraction", type=float, default=0.1,
                   help="share of each category's training shapes kept for validation (0: none, keep the last epoch)")
    p.add_argument("--pyramid-seeds", type=int, default=2, help="pyramids per shape, one drawn per epoch (augmentation)")
    p.add_argument("--loss", choices=("area", "uniform"), default="area", help="face weighting of the cross-entropy")
    p.add_argument("--half", action="store_true", help="store model.safetensors weights as float16")
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    import shlex

    from .datasets import DatasetError
    from .labels import LabelError
    from .models import ModelError
    from .train import TrainConfig, TrainError, train

    config = TrainConfig(
        dataset=args.dataset, out=args.out, categories=args.categories, epochs=args.epochs, width=args.width,
        work_faces=args.work_faces, folds=args.folds, fold=args.fold, seed=args.seed, resume=args.resume,
        progress=args.progress, sort=not args.no_sort, max_shapes=args.max_shapes, threads=args.threads,
        val_fraction=args.val_fraction, pyramid_seeds=args.pyramid_seeds, loss=args.loss, half=args.half,
        command="sfcn " + shlex.join(sys.argv[1:]),
    )
    try:
        result = train(config)
    except (TrainError, DatasetError, LabelError, ModelError) as exc:
        raise UserError(str(exc)) from None
    if args.progress == "bar":
        best = result["best"] or {}
        acc = best.get("val_accuracy")
        print(f"model: {result['model']} (epoch {best.get('epoch')}, validation accuracy "
              f"{'-' if acc is None else f'{acc:.4f}'})")
    return 0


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
