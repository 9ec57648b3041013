"""The `sfcn` command line: features, segment, prepare, train, finetune, ensemble, eval, demo.

Each subcommand is a pair `_add_<name>(subparsers)` / `_run_<name>(args) -> int`. An error the user can fix
(any `sfcn_core.errors.SFCNError`: a bad mesh, label file, model, dataset or argument) is printed as one line
on stderr and exits with status 2; no traceback.
"""
from __future__ import annotations

import argparse
import contextlib
import sys

from .errors import SFCNError, require_torch


class UserError(SFCNError):
    """A command-line argument or output path that cannot be used: printed as one line, exit status 2."""


EXTRA_GROUPS = ("sdf", "curvature", "hks")  # sfcn_core.shape_features.EXTRA_CHANNELS, without importing numpy here


def _add_batch_options(p, what: str) -> None:
    """--workers and --scheduler: where a batch runs (sfcn_core.batch.run_jobs)."""
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help=f"local worker processes for the {what}, each loading the models once (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help=f"run the {what} on a running Dask cluster (tcp://host:8786, tls://...; TLS from the Dask "
                        "config): its workers read and write the same paths; only a cluster you control")


def _batch_bar(total: int, desc: str, done: int = 0):
    """The batch's tqdm bar on stderr, starting at ``done`` (the skipped), drawn only for a person watching
    (a terminal)."""
    import shutil

    from tqdm import tqdm

    # the size tqdm reads from a terminal that reports 0 x 0 (some ptys) hides the bar: as in _stage_progress
    return tqdm(total=total, initial=done, unit="mesh", desc=desc, file=sys.stderr, disable=not sys.stderr.isatty(),
                ncols=shutil.get_terminal_size().columns, nrows=shutil.get_terminal_size().lines)


def _job_path(path, scheduler: str | None) -> str | None:
    """``path`` as a job gets it: absolute for a cluster, whose workers run in other folders."""
    from pathlib import Path

    if path is None:
        return None
    return str(Path(path).resolve()) if scheduler else str(path)


def _batch_row(result, call_mesh: str, fields: dict) -> dict:
    """A job's row, or the row of a call that could not run (its exception)."""
    if isinstance(result, dict):
        return result
    return {**fields, "path": call_mesh, "error": f"{call_mesh}: the worker running it failed ({result})"}


# -- features ----------------------------------------------------------------------------------
def _add_features(sub) -> None:
    p = sub.add_parser(
        "features",
        help="compute per-face features (AGD, shape context, spin image)",
        description="Compute the 95 per-face feature channels of meshes (and any --extra groups after them) "
        "into the shared cache, and write them as .npz (features (faces, C) float32 in the file's face order, "
        "channels (C,) names) with -o.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="mesh files or folders (searched recursively)")
    p.add_argument("-o", "--out", help="OUT.npz for one mesh, else a folder for <relative path>.npz files")
    p.add_argument("--exact", action="store_true", help="every vertex as a target (slow; the reference)")
    p.add_argument("--targets", type=int, default=None, help="sampled target vertices (default: the library's)")
    p.add_argument("--extra", nargs="+", default=[], choices=EXTRA_GROUPS, metavar="GROUP",
                   help="channels after the 95: sdf (shape diameter), curvature (mean, Gaussian), "
                        "hks (heat kernel signature)")
    _add_batch_options(p, "meshes")
    p.set_defaults(run=_run_features)


def _run_features(args) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from .batch import find_meshes, mirror_outputs, run_jobs
    from .features import DEFAULT_N_TARGETS, FeatureSettings, features_file_job

    if args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if args.targets is not None and args.targets < 1:
        raise UserError(f"--targets must be at least 1, got {args.targets}")
    settings = FeatureSettings(n_targets=None if args.exact else (args.targets or DEFAULT_N_TARGETS),
                               extra=tuple(args.extra)).to_dict()
    found = find_meshes(args.paths)
    outputs: list[str | None] = [None] * len(found)
    if args.out:
        out = Path(args.out)
        if len(found) == 1 and out.suffix.lower() == ".npz":
            outputs = [str(out)]
        else:
            outputs = [str(o) for o in mirror_outputs(found, out, ".npz")]
    calls = [(_job_path(m, args.scheduler), settings, _job_path(o, args.scheduler))
             for (m, _), o in zip(found, outputs)]
    failures = 0
    total_faces = 0
    results = run_jobs(features_file_job, calls, workers=args.workers, scheduler=args.scheduler)
    bar = _batch_bar(len(found), "features") if len(found) > 1 else None
    try:
        for i, result in results:
            if bar is not None:
                bar.update(1)
            path, n_faces, seconds, error = (result if isinstance(result, tuple)
                                             else (calls[i][0], 0, 0.0, f"{calls[i][0]}: the worker failed ({result})"))
            if error is not None:
                failures += 1
                tqdm.write(f"sfcn: error: {error}", file=sys.stderr)
                continue
            total_faces += n_faces
            if len(found) == 1:
                print(f"{path}: {n_faces} faces, {seconds:.2f} s")
    finally:
        if bar is not None:
            bar.close()
    if len(found) > 1:
        print(f"{len(found) - failures} of {len(found)} meshes, {total_faces} faces")
    if failures:
        if len(found) == 1:
            return 2
        print(f"sfcn: error: {failures} of {len(found)} meshes failed", file=sys.stderr)
        return 2
    return 0


# -- segment -----------------------------------------------------------------------------------
WRITE_SUFFIXES = (".ply", ".vtp", ".obj", ".seg")  # sfcn_core.labels.WRITE_SUFFIXES, without importing numpy here


def _add_segment(sub) -> None:
    p = sub.add_parser(
        "segment",
        help="segment a mesh and write a labelled PLY (or .vtp, .obj, .seg)",
        description="Segment a mesh with SFCN models and write its labels, in the format the suffix of -o "
        "names: .ply (per-face 'label', 'quality' and colour; header lines 'comment category <C>' and "
        "'comment label <id> <name>'), .vtp (VTK PolyData with a 'label' cell array, for pyvista and "
        "ParaView), .obj (one group per label) or .seg (one id per line). Without --model the bundled models "
        "are used; without --category the category is chosen automatically and reported. Several meshes or "
        "folders with -o OUTDIR are a batch: OUTDIR/<path relative to the folder given>.ply each, complete "
        "outputs skipped (--overwrite redoes them), a failed mesh reported without stopping the others "
        "(exit status 2 if any failed).",
        add_help=False,
    )
    p.add_argument("-h", "--help", action=_SegmentHelp, nargs=0, help="show this help message and exit")
    p.add_argument("meshes", nargs="+", metavar="MESH",
                   help="mesh files (OFF, OBJ, PLY, STL, GLB, glTF) or folders (searched recursively)")
    p.add_argument("--model", action="append", metavar="M",
                   help="model file (.safetensors); repeat for several (default: the bundled models)")
    p.add_argument("--category", metavar="C", help="the mesh's category (default: chosen automatically)")
    p.add_argument("--no-graphcut", action="store_true", help="skip the graph-cut refinement")
    p.add_argument("--smoothness", type=float, metavar="S",
                   help="graph-cut smoothness (default: the model's value for the category)")
    p.add_argument("--variants", type=int, metavar="N",
                   help="average the network over N preparations of the mesh (other work-mesh sizes; "
                        "default: the model's)")
    p.add_argument("--scribbles", metavar="S.txt",
                   help="corrections: one '<face> <label>' line per painted file face (0-based, the order of "
                        "the PLY/.seg written; label with or without 'Category/'; '#' comments); the painted "
                        "faces keep their label and spread it to their part (one mesh)")
    p.add_argument("-o", "--out", required=True, metavar="OUT",
                   help=f"the labelled file to write ({', '.join(WRITE_SUFFIXES)}) for one mesh; for several "
                        "meshes or a folder, the folder to write OUT/<path relative to the folder given>.ply into")
    p.add_argument("--json", action="store_true",
                   help='print one JSON object: {"faces", "category", "category_given", "category_scores" '
                        '({category: probability} of the automatic choice; null when given), "category_confident", '
                        '"label_names", "labels", "seconds"} (and "scribbles": {"file", "painted", "changed"} with '
                        '--scribbles); no progress lines (one mesh)')
    _add_batch_options(p, "meshes")
    p.add_argument("--overwrite", action="store_true",
                   help="a batch segments every mesh again (default: it skips those whose output is complete)")
    p.add_argument("--report", metavar="OUT.jsonl",
                   help="a batch writes one JSON line per mesh: path, output, category, category_confident "
                        "(null when skipped), faces, seconds, error, skipped, warnings")
    p.set_defaults(run=_run_segment)


class _SegmentHelp(argparse.Action):
    """-h: the help, ending with the categories the bundled models know (read only when asked for)."""

    def __call__(self, parser, namespace, values, option_string=None):
        parser.epilog = _bundled_categories_line()
        parser.print_help()
        parser.exit()


def _bundled_model_files() -> list:
    # sfcn_core.models.bundled_model_paths() ($SFCN_MODELS_DIR, else resources/models) without importing
    # torch (seconds), so --help stays fast; tests/test_export.py checks that the two agree
    import os
    from pathlib import Path

    from .resources import resource_path

    folder = os.environ.get("SFCN_MODELS_DIR") or resource_path("models")
    return sorted(Path(folder).glob("*.safetensors"))


def _segment_model_files(given, category) -> tuple[list, dict]:
    """(the model files `sfcn segment` reads: ``given`` or the bundled ones, {file: its work faces} of those
    it loads only for a mesh the preparation subdivides): with no category given, the models of meshes of
    few triangles (`category.for_few_triangles`, read from the file's header), which the automatic choice
    leaves out for any other mesh, unless every model is one."""
    from .category import for_few_triangles
    from .models import bundled_model_paths, preparation_metadata, read_header
    from .prepare import PrepSettings

    paths = list(given) if given else bundled_model_paths()
    if category is not None:
        return paths, {}
    deferred = {}
    for path in paths:
        meta = read_header(path)[1]
        if for_few_triangles(meta):
            try:
                deferred[path] = PrepSettings.from_dict(preparation_metadata(meta, str(path))[0]).work_faces
            except (TypeError, ValueError):  # ModelError is a ValueError too: the load reports it
                return paths, {}
    return (paths, {}) if len(deferred) == len(paths) else (paths, deferred)


def _bundled_categories_line() -> str:
    """"categories of the bundled models (--category): A, B, ..." from the files' metadata headers only."""
    import json

    from safetensors import safe_open

    categories: dict[str, None] = {}
    for path in _bundled_model_files():
        try:
            with safe_open(str(path), "numpy") as f:
                categories.update(dict.fromkeys(json.loads((f.metadata() or {}).get("categories", "{}"))))
        except Exception as exc:  # a broken file is reported when it is loaded; the help still shows
            return f"the bundled model {path.name} cannot be read ({exc})"
    if not categories:
        return "no bundled model: give --model"
    return f"categories of the bundled models (--category): {', '.join(categories)}"


@contextlib.contextmanager
def _warnings_to_stderr():
    """Warnings raised inside the block, printed once each as one line on stderr when it ends."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    for message in dict.fromkeys(str(w.message) for w in caught):
        print(f"sfcn: warning: {message}", file=sys.stderr)


def _segment_with_warnings(mesh, models, **options):
    """pipeline.segment with its warnings (sfcn_core.batch.segment_with_warnings) printed as one line each
    on stderr."""
    from .batch import segment_with_warnings

    seg, messages = segment_with_warnings(mesh, models, **options)
    for message in messages:
        print(f"sfcn: warning: {message}", file=sys.stderr)
    return seg


@contextlib.contextmanager
def _stage_progress(stream):
    """A ``progress(stage, fraction)`` for pipeline.segment that draws one tqdm line per stage on
    ``stream``; closes the last line when the block ends."""
    import shutil

    from tqdm import tqdm

    bar = None

    def progress(stage: str, fraction: float) -> None:
        nonlocal bar
        if bar is None or bar.desc != stage:
            if bar is not None:
                bar.close()
            bar = tqdm(total=100, desc=stage, file=stream, leave=True, mininterval=0.2,
                       # the size tqdm reads from a terminal that reports 0 x 0 (some ptys) hides the bar
                       ncols=shutil.get_terminal_size().columns, nrows=shutil.get_terminal_size().lines,
                       bar_format="{desc:>8s} {percentage:3.0f}%|{bar:24}| {elapsed}")
        bar.update(max(round(100 * fraction) - bar.n, 0))

    try:
        yield progress
    finally:
        if bar is not None:
            bar.close()


def _wants_progress(args, stream) -> bool:
    """Progress lines only for a person watching: stderr a terminal and no --json."""
    return not args.json and stream.isatty()


def _is_batch(args) -> bool:
    """One mesh file to a file name with a suffix, and no batch option: the one-mesh run; anything else
    (several meshes, a folder, -o without a suffix, --workers, --scheduler, --report) a batch."""
    from pathlib import Path

    one = len(args.meshes) == 1 and not Path(args.meshes[0]).is_dir()
    return not (one and Path(args.out).suffix and args.workers == 1 and not args.scheduler and not args.report)


def _run_segment(args) -> int:
    import json
    import time
    from pathlib import Path

    from .atomic import output_problem

    if _is_batch(args):
        if args.scribbles:
            raise UserError("--scribbles is for one mesh (its faces are one file's); segment a batch without it")
        return _run_segment_batch(args)
    started = time.perf_counter()
    out = Path(args.out)
    if out.suffix.lower() not in WRITE_SUFFIXES:  # every output problem before the long work
        raise UserError(f"{out}: the output must be one of {', '.join(WRITE_SUFFIXES)}")
    problem = output_problem(out)
    if problem is not None:
        raise UserError(f"{out}: {problem}")
    if args.smoothness is not None and not args.smoothness >= 0:
        raise UserError(f"--smoothness must be >= 0, got {args.smoothness}")
    if args.variants is not None and args.variants < 1:
        raise UserError(f"--variants must be >= 1, got {args.variants}")
    from .labels import write_labels
    from .read_mesh import load_mesh

    mesh = load_mesh(args.meshes[0])  # before the models load: a bad mesh fails fast
    scribbles = None
    if args.scribbles:
        from .scribbles import read_scribbles

        scribbles = read_scribbles(args.scribbles, mesh.n_source_faces)  # lines and faces before the work
    from concurrent.futures import ThreadPoolExecutor

    from .pipeline import STAGES, load_models
    from .prepare import repair_mesh, subdivides

    # the models load on a thread while the mesh is repaired (kept for the segmentation: prepare.repair_mesh);
    # the repairs are numpy work that mostly leaves the GIL free, and on a big mesh they take as long as the
    # models. A model the automatic choice would leave out for this mesh (`category.admits`) is not loaded.
    paths, deferred = _segment_model_files(args.model, args.category)
    with ThreadPoolExecutor(max_workers=1) as pool:
        loading = pool.submit(load_models, [p for p in paths if p not in deferred] if paths else None)
        repaired, _ = repair_mesh(mesh)
        models = loading.result()
    if any(subdivides(repaired, work_faces) for work_faces in deferred.values()):
        models = load_models(paths)
    load_seconds = time.perf_counter() - started
    progress = _stage_progress(sys.stderr) if _wants_progress(args, sys.stderr) else contextlib.nullcontext()
    with progress as report:
        seg = _segment_with_warnings(mesh, models, category=args.category, graphcut=not args.no_graphcut,
                                     smoothness=args.smoothness, variants=args.variants, progress=report)
    corrected = None
    made_by = seg.made_by()
    if scribbles is not None:
        corrected = _apply_scribbles(seg, scribbles, 0.0 if args.no_graphcut else seg.smoothness)
        made_by.append(f"corrected by the {corrected['painted']} painted faces of {Path(corrected['file']).name}")
    try:
        write_labels(out, mesh, seg.labels, seg.label_names, seg.category, made_by=made_by)
    except OSError as exc:
        raise UserError(f"{out}: cannot write the file ({exc.strerror or exc})") from None
    seconds = {"load": load_seconds, **{stage: seg.seconds[stage] for stage in STAGES}}
    seconds["total"] = time.perf_counter() - started
    counts = seg.label_counts()
    if args.json:
        print(json.dumps({
            "faces": int(mesh.n_source_faces),
            "category": seg.category,
            # given: no choice was made, so no scores, and nothing to doubt
            "category_given": args.category is not None,
            "category_scores": None if args.category is not None else {
                c: round(float(v), 4) for c, v in sorted(seg.category_scores.items(), key=lambda kv: -kv[1])},
            "category_confident": bool(seg.category_confident),
            "label_names": list(seg.label_names),
            "labels": counts,
            "seconds": {k: round(v, 4) for k, v in seconds.items()},
            **({} if corrected is None else {"scribbles": corrected}),
        }))
        return 0
    print(f"{mesh.path}: {mesh.n_source_faces} faces")
    if args.category is None and len(seg.category_scores) > 1:
        ranked = sorted(seg.category_scores.items(), key=lambda kv: -kv[1])
        scores = ", ".join(f"{c} {s:.2f}" for c, s in ranked[:5])
        doubt = "" if seg.category_confident else ", not confident"
        print(f"category: {seg.category} (chosen automatically{doubt}; scores {scores})")
    else:
        print(f"category: {seg.category}")
    print("labels: " + ", ".join(f"{name} {n}" for name, n in counts.items()))
    cut = "off" if args.no_graphcut else f"smoothness {seg.smoothness:g}"
    views = "" if seg.variants == 1 else f" ({seg.variants} preparations averaged)"
    print(f"graph cut: {cut}; model: {seg.model.path}{views}")
    if corrected is not None:
        print(f"scribbles: {corrected['painted']} faces painted, {corrected['changed']} faces changed by them")
    print("seconds: " + ", ".join(f"{k} {v:.3f}" for k, v in seconds.items()))
    print(f"wrote {out}")
    return 0


def _apply_scribbles(seg, scribbles, smoothness: float) -> dict:
    """Replace the segmentation's labels by the strokes' correction (`corrections.Corrector`); returns
    {"file", "painted", "changed"} (file faces) for the report."""
    import numpy as np

    from .corrections import Corrector

    ids = scribbles.label_ids(seg.label_names)
    triangles, labels = scribbles.triangles(seg.mesh, ids)
    before = seg.mesh.to_source_faces(seg.labels)
    seg.refined = Corrector.from_segmentation(seg).refine(triangles, labels, smoothness)
    changed = int(np.count_nonzero(seg.mesh.to_source_faces(seg.labels) != before))
    return {"file": scribbles.path, "painted": int(scribbles.faces.size), "changed": changed}


def _run_segment_batch(args) -> int:
    import time
    from pathlib import Path

    from tqdm import tqdm

    from .batch import find_meshes, is_complete, labelled_ply_header, mirror_outputs, run_jobs, segment_file_job
    from .batch import write_report as write_jsonl

    started = time.perf_counter()
    if args.json:
        raise UserError("--json is for one mesh; a batch writes one JSON line per mesh with --report OUT.jsonl")
    if args.smoothness is not None and not args.smoothness >= 0:
        raise UserError(f"--smoothness must be >= 0, got {args.smoothness}")
    if args.variants is not None and args.variants < 1:
        raise UserError(f"--variants must be >= 1, got {args.variants}")
    if args.report and Path(args.report).is_dir():
        raise UserError(f"{args.report}: is a folder, not a file")
    found = find_meshes(args.meshes)
    out = Path(args.out)
    if len(found) == 1 and out.suffix.lower() in WRITE_SUFFIXES and not out.is_dir():
        outputs = [out]
    else:
        outputs = mirror_outputs(found, out, ".ply")
    for model in args.model or []:  # a missing model file fails the batch before it starts, not every mesh
        if not Path(model).is_file():
            raise UserError(f"{model}: no such model file")
    models = [_job_path(m, args.scheduler) for m in args.model] if args.model else None
    options = {"category": args.category, "graphcut": not args.no_graphcut, "smoothness": args.smoothness,
               "variants": args.variants}

    rows: list[dict | None] = [None] * len(found)
    calls, todo = [], []
    for k, ((mesh, _), output) in enumerate(zip(found, outputs)):
        if not args.overwrite and is_complete(output):
            faces, category = labelled_ply_header(output) or (None, None)
            rows[k] = {"path": str(mesh), "output": str(output), "category": category, "category_confident": None,
                       "faces": faces,
                       "seconds": 0.0, "error": None, "skipped": True, "warnings": []}
        else:
            calls.append((_job_path(mesh, args.scheduler), _job_path(output, args.scheduler), models, options))
            todo.append(k)
    results = run_jobs(segment_file_job, calls, workers=args.workers, scheduler=args.scheduler)
    bar = _batch_bar(len(found), "segment", done=len(found) - len(todo))
    try:
        for i, result in results:
            k = todo[i]
            row = _batch_row(result, calls[i][0], {"output": calls[i][1], "category": None,
                                                   "category_confident": None, "faces": None,
                                                   "seconds": None, "skipped": False, "warnings": []})
            row["path"], row["output"] = str(found[k][0]), str(outputs[k])  # as the user gave them
            rows[k] = row
            bar.update(1)
            for message in row["warnings"]:
                tqdm.write(f"sfcn: warning: {message}", file=sys.stderr)
            if row["error"] is not None:
                tqdm.write(f"sfcn: error: {row['error']}", file=sys.stderr)
    finally:
        bar.close()
        if args.report:
            try:
                write_jsonl(args.report, [r for r in rows if r is not None])
            except OSError as exc:
                print(f"sfcn: error: {args.report}: cannot write the report ({exc.strerror or exc})", file=sys.stderr)
    done = [r for r in rows if r is not None]
    failed = sum(r["error"] is not None for r in done)
    skipped = sum(r["skipped"] for r in done)
    faces = sum(r["faces"] or 0 for r in done if not r["skipped"] and r["error"] is None)
    print(f"{len(done) - failed - skipped} meshes segmented ({faces} faces), {skipped} skipped (complete), "
          f"{failed} failed, of {len(found)}; {time.perf_counter() - started:.1f} s; outputs in {out}")
    if failed:
        print(f"sfcn: error: {failed} of {len(found)} meshes failed"
              + (f"; see {args.report}" if args.report else ""), file=sys.stderr)
        return 2
    return 0


# -- prepare -----------------------------------------------------------------------------------
def _add_prepare(sub) -> None:
    p = sub.add_parser(
        "prepare",
        help="prepare a dataset's shapes into the shared cache before training",
        description="Fill the shared cache with the prepared work meshes (simplified mesh, features, pyramid) "
        "of a dataset's shapes, as sfcn train prepares them, so that training runs started afterwards find "
        "everything prepared. Give the same --work-faces, --augment and --extra-features as the training.",
    )
    p.add_argument("dataset", help="dataset folder (PSB, COSEG or labelled PLYs)")
    p.add_argument("--work-faces", type=int, default=4000, help="as in sfcn train (default 4000)")
    p.add_argument("--augment", type=int, default=1, help="preparation variants per shape, as in sfcn train")
    p.add_argument("--extra-features", nargs="+", default=[], choices=EXTRA_GROUPS, metavar="GROUP",
                   help="as in sfcn train: sdf, curvature, hks")
    _add_batch_options(p, "shapes")
    p.set_defaults(run=_run_prepare)


def _run_prepare(args) -> int:
    from tqdm import tqdm

    from .batch import prepare_file_job, run_jobs
    from .datasets import discover

    if args.augment < 1:
        raise UserError(f"--augment must be at least 1, got {args.augment}")
    shapes = discover(args.dataset)
    calls = [(_job_path(s.mesh_path, args.scheduler), args.work_faces, args.augment, list(args.extra_features))
             for s in shapes]
    failed, seconds = 0, 0.0
    results = run_jobs(prepare_file_job, calls, workers=args.workers, scheduler=args.scheduler)
    bar = _batch_bar(len(calls), "prepare")
    try:
        for i, result in results:
            row = _batch_row(result, calls[i][0], {"faces": None, "seconds": 0.0})
            bar.update(1)
            seconds += row["seconds"] or 0.0
            if row["error"] is not None:
                failed += 1
                tqdm.write(f"sfcn: error: {row['error']}", file=sys.stderr)
    finally:
        bar.close()
    print(f"prepared {len(shapes) - failed} of {len(shapes)} shapes x {args.augment} variants: {seconds:.1f} s of work")
    if failed:
        print(f"sfcn: error: {failed} of {len(shapes)} shapes failed", file=sys.stderr)
        return 2
    return 0


# -- train -------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train an SFCN model on a labelled dataset folder",
        description="Train an SFCN on a labelled dataset folder. Writes DIR/model.safetensors (best "
        "checkpoint), DIR/last.safetensors + optimizer.safetensors + state.json (for --resume) and "
        "DIR/history.jsonl. Several processes: torchrun --nproc_per_node=N -m sfcn_core.cli train ...",
    )
    p.add_argument("dataset", help="dataset folder (PSB <Category>/<id>.off + <id>_labels.txt, COSEG, labelled PLY, "
                   "or a MeshCNN set, whose train split only is used)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--categories", nargs="+", metavar="C", help="train on these categories only (default: all)")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--width", type=float, default=0.5, help="channel width multiplier (1 = the thesis's 64..1024)")
    p.add_argument("--work-faces", type=int, default=4000, help="simplify training meshes to this many triangles")
    p.add_argument("--folds", type=int, help="k-fold cross-validation: number of folds")
    p.add_argument("--fold", type=int, help="the held-out fold (0..K-1), evaluated each epoch as test accuracy")
    p.add_argument("--seed", type=int, default=0, help="the folds' and validation split's seed")
    p.add_argument("--init-seed", type=int, metavar="S",
                   help="seed of the initialisation, shuffling and dropout (default: --seed); runs that differ "
                        "only in it are ensemble members")
    p.add_argument("--resume", action="store_true", help="continue the run in DIR where it stopped")
    p.add_argument("--progress", choices=("bar", "jsonl", "none"), default="bar",
                   help="jsonl: one JSON object per step and epoch on stdout")
    p.add_argument("--no-sort", action="store_true", help="do not sort neighbours in the generating layers")
    p.add_argument("--max-shapes", type=int, help="use at most N shapes (taken round-robin over categories)")
    p.add_argument("--threads", type=int, help="torch threads per process")
    p.add_argument("--val-fraction", type=float, default=0.1,
                   help="share of each category's training shapes kept for validation (0: none, keep the last epoch)")
    p.add_argument("--augment", type=int, default=1, metavar="N",
                   help="N preparations per shape (work faces +-10%%, +-20%%.., other pyramid seeds), "
                        "one drawn per epoch")
    p.add_argument("--loss", choices=("area", "uniform"), default="area", help="face weighting of the cross-entropy")
    p.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                   help="Adam at lr 1e-3 throughout (the thesis), or from 1e-3 with a cosine decay to 2%% "
                        "over the epochs")
    p.add_argument("--weight-decay", type=float, default=0.0, metavar="W",
                   help="decoupled weight decay (AdamW) W; 0 (default) is plain Adam, as the thesis")
    p.add_argument("--dropout", type=float, default=0.4, metavar="P",
                   help="dropout between the two 1x1 layers (default 0.4, as the thesis)")
    p.add_argument("--half", action="store_true", help="store model.safetensors weights as float16")
    p.add_argument("--extra-features", nargs="+", default=[], choices=EXTRA_GROUPS, metavar="GROUP",
                   help="input channels after the thesis's 95: sdf (shape diameter), curvature (mean, Gaussian), "
                        "hks (heat kernel signature)")
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    import shlex

    require_torch("sfcn train")
    from .train import TrainConfig, train

    config = TrainConfig(
        dataset=args.dataset, out=args.out, categories=args.categories, epochs=args.epochs, width=args.width,
        work_faces=args.work_faces, folds=args.folds, fold=args.fold, seed=args.seed, init_seed=args.init_seed,
        resume=args.resume,
        progress=args.progress, sort=not args.no_sort, max_shapes=args.max_shapes, threads=args.threads,
        val_fraction=args.val_fraction, augment=args.augment, loss=args.loss, half=args.half,
        lr_schedule=args.lr_schedule, weight_decay=args.weight_decay, dropout=args.dropout,
        extra_features=args.extra_features, command="sfcn " + shlex.join(sys.argv[1:]),
    )
    result = train(config)
    if args.progress == "bar":
        best = result["best"] or {}
        acc = best.get("val_accuracy")
        print(f"model: {result['model']} (epoch {best.get('epoch')}, validation accuracy "
              f"{'-' if acc is None else f'{acc:.4f}'})")
    return 0


# -- finetune ----------------------------------------------------------------------------------
def _add_finetune(sub) -> None:
    p = sub.add_parser(
        "finetune",
        help="give a joint model a head of its own per category, trained on that category's shapes",
        description="Per-category heads for a model over several categories: each category gets its own copy "
        "of the last two transposed convolutions and of the output layer, trained on that category's shapes "
        "(the ones the model was trained on, from its metadata) with the rest of the network frozen. Writes "
        "a new model file; an ensemble is fine-tuned member by member. With --shapes DIR the heads learn "
        "from the labelled shapes of DIR instead (the viewer's Add to dataset writes such a folder): a "
        "category the model does not have becomes a new one, with the folder's labels.",
    )
    p.add_argument("model", help="the model file to start from (.safetensors)")
    p.add_argument("-o", "--out", required=True, metavar="OUT", help="the model file to write (.safetensors)")
    p.add_argument("--dataset", metavar="DIR",
                   help="where the model's training shapes are (default: the dataset its metadata names)")
    p.add_argument("--shapes", metavar="DIR",
                   help="train on the labelled shapes of this folder instead of the model's own; a category "
                   "the model does not have gets a new head with the folder's label names")
    p.add_argument("--categories", nargs="+", metavar="C", help="give heads to these categories only (default: all)")
    p.add_argument("--add-shapes", nargs="+", metavar="DIR",
                   help="more labelled folders: their shapes of the categories being fine-tuned (labels matched "
                   "by name) join the training shapes")
    p.add_argument("--epochs", type=int, default=10, help="passes over each category's shapes (default 10)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate for the heads (default 1e-3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the shape order and dropout")
    p.add_argument("--loss", choices=("area", "uniform"),
                   help="the heads' cross-entropy: area-weighted, or uniform (every face alike); default: the loss "
                        "the model was trained with")
    p.add_argument("--threads", type=int, help="torch threads")
    p.add_argument("--progress", choices=("bar", "jsonl", "none"), default="bar",
                   help="jsonl: one JSON object per category and epoch on stdout")
    p.set_defaults(run=_run_finetune)


def _run_finetune(args) -> int:
    import shlex

    require_torch("sfcn finetune")
    from .finetune import FinetuneConfig, finetune

    config = FinetuneConfig(model=args.model, out=args.out, dataset=args.dataset, shapes=args.shapes,
                            categories=args.categories, add_shapes=args.add_shapes,
                            epochs=args.epochs, lr=args.lr, seed=args.seed, loss=args.loss, threads=args.threads,
                            progress=args.progress, command="sfcn " + shlex.join(sys.argv[1:]))
    report = finetune(config)
    if args.progress == "bar":
        s = report["summary"]
        fmt = lambda v: "-" if v is None else f"{v:.4f}"  # noqa: E731
        print(f"wrote {args.out}: training accuracy {fmt(s['train_before'])} -> {fmt(s['train_after'])}, "
              f"held out {fmt(s['test_before'])} -> {fmt(s['test_after'])} ({report['seconds']:.0f} s)")
    return 0


# -- ensemble ----------------------------------------------------------------------------------
def _add_ensemble(sub) -> None:
    p = sub.add_parser(
        "ensemble",
        help="combine models trained on the same data with other --init-seed into one model file",
        description="One model file whose network averages the members' logits. The members must share "
        "architecture (apart from the width), labels, categories, input channels, preparation and "
        "standardisation (runs of sfcn train on the same data that differ in --init-seed); "
        "the metadata is the first member's, with each "
        "member's training and validation under 'ensemble'.",
    )
    p.add_argument("models", nargs="+", metavar="MODEL", help="member model files (.safetensors), 2 or more")
    p.add_argument("-o", "--out", required=True, metavar="OUT", help="the ensemble's model file (.safetensors)")
    p.add_argument("--half", action="store_true", help="store the weights as float16")
    p.set_defaults(run=_run_ensemble)


def _run_ensemble(args) -> int:
    require_torch("sfcn ensemble")
    from .models import combine_models, load_model, save_model

    net, meta = combine_models([load_model(path) for path in args.models])
    save_model(args.out, net, meta, half=args.half)
    print(f"wrote {args.out}: {len(args.models)} members, {len(meta['label_names'])} labels")
    return 0


# -- eval --------------------------------------------------------------------------------------
def _add_eval(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate models on a labelled dataset folder",
        description="Face accuracy per shape, without and with the graph cut, per-category means and the mean "
        "over categories: area-weighted (accuracy: area of correctly labelled faces over the labelled area, "
        "the SFCN authors' metric) and per face (face_accuracy: share of labelled faces right, as PD-MeshNet "
        "and most peers report); on MeshCNN's sets with soft edge labels (sseg/) also MeshCNN's own edge "
        "accuracy (edge_accuracy). Beside them the Princeton Segmentation Benchmark's partition measures "
        "(rand_index_error, gce, lce, hamming_distance; 0 is perfect) of the labels taken as connected parts, "
        "against the ground truth's parts or the segmentations of --segmentations. The category of each "
        "shape is its folder's; labels are matched to the model by name.",
    )
    p.add_argument("dataset", help="dataset folder (PSB, COSEG, MeshCNN's <set>/{train,test,seg,sseg} or "
                   "labelled PLYs)")
    p.add_argument("--split", choices=("train", "test", "all"),
                   help="of a MeshCNN set, the split to evaluate (default: test, as MeshCNN's test.py; with "
                   "--folds, train)")
    p.add_argument("--model", action="append", metavar="M",
                   help="model file (.safetensors); repeat for several (default: the bundled models)")
    p.add_argument("--json", metavar="OUT", help="write the report as JSON to OUT")
    p.add_argument("--report", metavar="DIR",
                   help="write an HTML report to DIR/index.html: the table, a confusion matrix per category and "
                   "renders of each category's worst shapes (images and report.json beside it)")
    p.add_argument("--categories", nargs="+", metavar="C", help="evaluate these categories only")
    p.add_argument("--folds", type=int, metavar="K",
                   help="with --fold: evaluate fold I's held-out shapes; without: cross-validation, fold i's "
                   "held-out shapes with the i-th --model (give K models, fold 0 first); the held-out shapes "
                   "are those a model's metadata records, where it does")
    p.add_argument("--fold", type=int, metavar="I", help="the held-out fold (0..K-1), as in sfcn train")
    p.add_argument("--seed", type=int, default=0, help="the folds' seed (as in sfcn train; default 0)")
    p.add_argument("--smoothness", type=float, metavar="S",
                   help="graph-cut smoothness (default: the model's value for the category)")
    p.add_argument("--as-category", metavar="C",
                   help="score every shape as the models' category C, whatever the dataset calls it (MeshCNN's "
                   "human_seg as Human)")
    p.add_argument("--match-labels", type=int, metavar="N",
                   help="for datasets whose label names are not the model's (numbered segments): name each "
                   "category's labels after the model's labels they overlap most, one to one, on its first N "
                   "shapes, which are then left out of the scores; the names are printed and kept in the JSON")
    p.add_argument("--segmentations", metavar="DIR",
                   help="compare the partitions with the segmentations DIR/<shape id>.seg (one segment id a "
                   "triangle, as the PSB benchmark's human segmentations) instead of the ground truth's parts")
    _add_batch_options(p, "shapes")
    p.set_defaults(run=_run_eval)


def _run_eval(args) -> int:
    import json
    from pathlib import Path

    from .atomic import atomic_write
    from .evaluate import cross_validate, evaluate, fold_shapes, seen_in_training, select_shapes
    from .pipeline import load_models

    if args.smoothness is not None and not args.smoothness >= 0:
        raise UserError(f"--smoothness must be >= 0, got {args.smoothness}")
    if args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if args.report and Path(args.report).exists() and not Path(args.report).is_dir():
        raise UserError(f"{args.report}: exists and is not a folder")
    cross = args.folds is not None and args.fold is None
    if cross and len(args.model or []) != args.folds:
        raise UserError(f"--folds {args.folds} without --fold evaluates each fold with its own model: give "
                        f"--model {args.folds} times, fold 0 first (got {len(args.model or [])})")
    if args.match_labels is not None and (args.match_labels < 1 or cross):
        raise UserError("--match-labels takes a number of shapes >= 1, and evaluates one model set, not "
                        "--folds without --fold")
    models = load_models(args.model)
    # each fold's held-out shapes as its model records them, where it does (else as kfold deals them)
    if cross:
        folds = fold_shapes(args.dataset, args.categories, args.folds, args.seed, args.split, models)
    else:
        shapes = select_shapes(args.dataset, args.categories, args.folds, args.fold, args.seed, args.split,
                               models[0] if args.model and len(models) == 1 else None)
    from .category import find_category

    if args.as_category:
        import dataclasses

        if not any(find_category(m, args.as_category) is not None for m in models):
            raise UserError(f"--as-category {args.as_category}: no model has that category")

        def shapes_as(part):
            return [dataclasses.replace(s, category=args.as_category) for s in part]

        if cross:
            folds = [shapes_as(f) for f in folds]
        else:
            shapes = shapes_as(shapes)
    renames, matched_on = None, []
    if args.match_labels:
        from .evaluate import matched_names

        by_category: dict[str, list] = {}  # of the categories a model has (the others are skipped below)
        for s in shapes:
            if any(find_category(m, s.category) is not None for m in models):
                by_category.setdefault(s.category, []).append(s)
        matched_on = [s for part in by_category.values() for s in part[:args.match_labels]]
        if len(matched_on) == len(shapes):
            raise UserError(f"--match-labels {args.match_labels} leaves no shape to score")
        with _warnings_to_stderr():
            renames = matched_names(matched_on, models)
        shapes = [s for s in shapes if s not in matched_on]
        for category, names in renames.items():
            print(f"sfcn: labels of {category} matched on {sum(s.category == category for s in matched_on)} "
                  f"shapes (left out of the scores): "
                  + ", ".join(f"{a} -> {b}" for a, b in names.items()), file=sys.stderr)

    def progress(i, n, row):
        print(f"[{i}/{n}] {row['category']} {row['mesh']}: accuracy {row['accuracy']:.4f}, with graph cut "
              f"{row['accuracy_graphcut']:.4f}; per face {row['face_accuracy']:.4f}, with graph cut "
              f"{row['face_accuracy_graphcut']:.4f} ({row['seconds']:.2f} s)", flush=True)

    labelled = []  # (row, ShapeLabels) of every shape, for --report
    keep = (lambda row, labels: labelled.append((row, labels))) if args.report else None
    with _warnings_to_stderr():
        if cross:
            report, skipped = cross_validate(folds, models, smoothness=args.smoothness, progress=progress,
                                             on_shape=keep, workers=args.workers, scheduler=args.scheduler,
                                             segmentations=args.segmentations)
        else:
            report, skipped = evaluate(shapes, models, smoothness=args.smoothness, progress=progress, on_shape=keep,
                                       workers=args.workers, scheduler=args.scheduler,
                                       segmentations=args.segmentations, renames=renames)
    notes = []
    scored = [s for part in (folds if cross else [shapes]) for s in part]
    splits = sorted({s.split for s in scored if s.split is not None})
    if splits:  # a MeshCNN set: say which of its splits the figures are on
        notes.append(f"MeshCNN's {' and '.join(splits)} split{'s' if len(splits) > 1 else ''} "
                     f"({len(scored)} shapes; --split train|test|all chooses)")
        print(f"sfcn: {notes[-1]}", file=sys.stderr)
    if renames:
        report["matched_labels"] = {"shapes": [str(s.mesh_path) for s in matched_on], "names": renames}
        notes.append("label names matched to the model's on " + ", ".join(Path(s.mesh_path).name for s in matched_on)
                     + " (not scored): " + "; ".join(f"{c}: " + ", ".join(f"{a} -> {b}" for a, b in n.items())
                                                    for c, n in renames.items()))
    notes.append("partition measures against "
                 + (f"the segmentations of {args.segmentations}" if args.segmentations else "the ground truth's parts"))
    if skipped:
        cats = sorted({s.category for s in skipped})
        notes.append(f"skipped {len(skipped)} shapes of categories the models lack: {', '.join(cats)}")
        print(f"sfcn: warning: {notes[-1]}", file=sys.stderr)
    if not report["shapes"]:
        raise UserError(f"{args.dataset}: no shape of a category the models know")
    pairs = zip(folds, ([m] for m in models)) if cross else [(shapes, models)]
    seen = sum(len(seen_in_training([s for s in part if s not in skipped], args.dataset, ms)) for part, ms in pairs)
    if seen:
        notes.append(f"{seen} of the {len(report['shapes'])} shapes were used to train the model (training or "
                     "validation): these figures are not held-out")
        print(f"sfcn: warning: {notes[-1]}", file=sys.stderr)
    def figures(row):  # area-weighted, per face, MeshCNN's edge accuracy where there is one, Rand index error
        edges = (f"  MeshCNN's edge accuracy {row['edge_accuracy']:.4f}  with graph cut "
                 f"{row['edge_accuracy_graphcut']:.4f}") if "edge_accuracy" in row else ""
        return (f"accuracy {row['accuracy']:.4f}  with graph cut {row['accuracy_graphcut']:.4f}  per face "
                f"{row['face_accuracy']:.4f}  with graph cut {row['face_accuracy_graphcut']:.4f}{edges}  "
                f"Rand index error {row['rand_index_error']:.4f}  with graph cut "
                f"{row['rand_index_error_graphcut']:.4f}")

    for cat, row in report["categories"].items():
        print(f"{cat:12s} {row['shapes']:4d} shapes  {figures(row)}")
    print(f"{'mean':12s} {len(report['categories']):4d} categories  {figures(report['mean'])}")
    if args.json:
        try:
            with atomic_write(args.json, "w") as f:
                json.dump(report, f, indent=1)
        except OSError as exc:
            raise UserError(f"{args.json}: cannot write the file ({exc.strerror or exc})") from None
        print(f"wrote {args.json}")
    if args.report:
        from .report import write_report

        title = f"sfcn eval {Path(args.dataset).name or args.dataset}" + (
            f" ({', '.join(args.categories)})" if args.categories else "")
        try:
            page = write_report(args.report, report, labelled, title=title, notes=notes)
        except OSError as exc:
            raise UserError(f"{args.report}: cannot write the report ({exc.strerror or exc})") from None
        print(f"wrote {page}")
    return 0


# -- demo (the headless job of `make run`) -----------------------------------------------------
def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="segment a mesh headlessly: labelled PLY and an off-screen render",
        description="Segment MESH with the bundled models, write DIR/sample_labelled.ply and an off-screen "
        "render DIR/sample.png with a legend (the job of `make run` where there is no display). Without a "
        "bundled model it computes features and pyramid and renders the AGD field instead.",
    )
    p.add_argument("mesh")
    p.add_argument("--out", default="out", metavar="DIR")
    p.add_argument("--model", action="append", metavar="M", help="model file instead of the bundled models")
    p.set_defaults(run=_run_demo)


def _run_demo(args) -> int:
    from pathlib import Path

    from .labels import label_colours, palette, write_labelled_ply
    from .models import bundled_model_paths
    from .pipeline import load_models, strip_category
    from .read_mesh import load_mesh
    from .render import render_png

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder")
    mesh = load_mesh(args.mesh)
    png = out / "sample.png"
    if not args.model and not bundled_model_paths():
        from .features import face_field
        from .prepare import PrepSettings, prepare_mesh

        print("no bundled model in resources/models yet: computing features and pyramid and rendering the "
              "AGD field instead of a segmentation")
        prepared = prepare_mesh(mesh, PrepSettings())
        agd = face_field(prepared.features, "agd")[prepared.to_work]
        render_png(png, mesh, scalars=agd, title=f"AGD of {mesh.name}")
        print(f"{mesh.path}: {mesh.n_faces} faces, work mesh {prepared.work_mesh.n_faces}, pyramid "
              f"h = {prepared.pyramid.h}; wrote {png}")
        return 0
    seg = _segment_with_warnings(mesh, load_models(args.model))
    ply = out / "sample_labelled.ply"
    try:
        write_labelled_ply(ply, mesh, seg.labels, seg.label_names, made_by=seg.made_by())
        colours = palette(len(seg.label_names))
        render_png(png, mesh, cell_rgb=label_colours(seg.labels), title=f"{mesh.name}: {seg.category}",
                    legend=[(strip_category(name, seg.category), colours[k].tolist())
                            for k, name in enumerate(seg.label_names)])
    except OSError as exc:
        raise UserError(f"{out}: cannot write ({exc.strerror or exc})") from None
    print(f"{mesh.path}: {mesh.n_faces} faces, category {seg.category}, "
          f"{seg.seconds['total']:.2f} s; wrote {ply} and {png}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="sfcn", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_features, _add_segment, _add_prepare, _add_train, _add_finetune, _add_ensemble, _add_eval,
                _add_demo):
        add(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except SFCNError as exc:  # anything else is a bug and keeps its traceback
        print(f"sfcn: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sfcn: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
