"""Decimation of big meshes (issue #21): two benches, each printing its figures.

Cold A/B: `sfcn segment MESH -o OUT.ply --json` in a fresh process with an emptied feature cache, for each
code tree given (a checkout or a `git archive` copy of another commit, e.g. main), the trees alternated
for ``--rounds`` rounds so that both see the same machine load; wall, CPU (user + system, children such as
the decimation helper included) and peak RSS by os.wait4, and the load average around each run:

    .venv/bin/python bench/bench_decimation.py --cold /work/.bigmeshes/Ant_90_1m.ply --trees OLD_TREE . [--rounds 3]

Ways (this tree, in one process): the placed mesh (merged, oriented, placed as `prepare_mesh` does)
decimated to 4,000 faces by one fast_simplification call, and by `prepare.cluster_vertices` then one call on
the clustered mesh (what `prepare.simplify` does from `prepare.CLUSTER_MIN_FACES`); wall and CPU:

    .venv/bin/python bench/bench_decimation.py --ways /work/.bigmeshes/Ant_90_1m.ply [--rounds 3]

Labels (this tree): PSB shapes split by midpoint subdivision (CATEGORY/ID/LEVELS, each level x4 faces), each
segmented with its category given, once with the work mesh of the whole mesh's decimation and once with the
clustered one (`prepare.CLUSTER_MIN_FACES` set above and below the mesh's size; a shape under
4 x CLUSTER_FACTOR x 4,000 faces is never clustered, so both ways are the same there): area-weighted
accuracy after the cut and of the network against the PSB ground truth, seconds of `pipeline.segment`
(each from an empty feature cache):

    .venv/bin/python bench/bench_decimation.py --labels Hand/182/3 Bust/303/2 ...

The big meshes are made by bench/big_meshes.py.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cold(mesh: str, trees: list[str], rounds: int) -> None:
    with tempfile.TemporaryDirectory(dir=ROOT / ".tmp" if (ROOT / ".tmp").is_dir() else None) as tmp:
        for _ in range(rounds):
            for k, tree in enumerate(trees):
                tree = str(Path(tree).resolve())
                cache = Path(tmp) / f"cache_{k}"
                shutil.rmtree(cache, ignore_errors=True)
                env = dict(os.environ, PYTHONPATH=tree, SFCN_CACHE_DIR=str(cache))
                load = os.getloadavg()[0]
                started = time.perf_counter()
                with open(Path(tmp) / "report.json", "wb") as out:
                    proc = subprocess.Popen([sys.executable, "-m", "sfcn_core.cli", "segment", mesh, "-o",
                                             str(Path(tmp) / f"out_{k}.ply"), "--json"],
                                            cwd=tree, env=env, stdout=out, stderr=subprocess.DEVNULL)
                    _, status, usage = os.wait4(proc.pid, 0)
                wall = time.perf_counter() - started
                if os.waitstatus_to_exitcode(status) != 0:
                    raise SystemExit(f"sfcn segment failed in {tree}")
                report = json.loads((Path(tmp) / "report.json").read_text())
                print(f"{tree}: wall {wall:.1f} s, CPU {usage.ru_utime + usage.ru_stime:.1f} s, peak RSS "
                      f"{usage.ru_maxrss / 1e6:.2f} GB, load average {load:.1f} -> {os.getloadavg()[0]:.1f}; its "
                      "seconds " + ", ".join(f"{a} {b:.2f}" for a, b in report["seconds"].items()), flush=True)


def ways(mesh_path: str, rounds: int) -> None:
    sys.path.insert(0, str(ROOT))
    from sfcn_core import prepare
    from sfcn_core.read_mesh import load_mesh
    from sfcn_core.repair import merge_coincident_vertices, normalise_placement, orient_faces

    mesh = normalise_placement(orient_faces(merge_coincident_vertices(load_mesh(mesh_path))))
    _ = mesh.edges, mesh.vertex_areas  # built by the repairs in `prepare_mesh` before the decimation
    for _ in range(rounds):
        for way in ("one call", "clustered"):
            wall, cpu = time.perf_counter(), time.process_time()
            if way == "one call":
                points, faces = prepare._decimate(mesh.vertices, mesh.faces, 4000, 7.0)
            else:
                clustered = prepare.cluster_vertices(mesh, prepare.CLUSTER_FACTOR * 4000)
                points, faces = prepare._decimate(*clustered, 4000, 7.0)
            note = f" (clustered: {clustered[1].shape[0]:,})" if way == "clustered" else ""
            print(f"{way:10s} wall {time.perf_counter() - wall:.2f} s, CPU {time.process_time() - cpu:.2f} s, "
                  f"{faces.shape[0]:,} faces{note}, load average {os.getloadavg()[0]:.1f}", flush=True)


def labels(shapes: list[str]) -> None:
    import warnings

    import numpy as np

    sys.path.insert(0, str(ROOT))
    from sfcn_core import metrics, pipeline, prepare
    from sfcn_core.evaluate import truth_ids
    from sfcn_core.labels import read_labels
    from sfcn_core.read_mesh import load_mesh

    psb = ROOT.parent / "shared" / "data" / "psb"
    models = pipeline.load_models(None)
    default_min = prepare.CLUSTER_MIN_FACES
    rows = {"whole": [], "clustered": []}
    cache_root = tempfile.mkdtemp(dir=ROOT / ".tmp" if (ROOT / ".tmp").is_dir() else None)
    print(f"{'shape':20s} {'faces':>9s}   whole: cut / network / s    clustered: cut / network / s")
    for spec in shapes:
        category, shape_id, levels = spec.split("/")
        source = psb / category / f"{shape_id}.off"
        mesh = load_mesh(source)
        truth = read_labels(source.with_name(f"{shape_id}_labels.txt"), mesh)
        truth_labels = truth.labels
        for _ in range(int(levels)):
            mesh = prepare.subdivide(mesh)
            truth_labels = np.tile(truth_labels, 4)  # subdivide's children: four blocks in the parent order
        line = f"{spec:20s} {mesh.n_faces:9,d}"
        for way in ("whole", "clustered"):
            prepare.CLUSTER_MIN_FACES = mesh.n_faces + 1 if way == "whole" else min(default_min, mesh.n_faces)
            os.environ["SFCN_CACHE_DIR"] = tempfile.mkdtemp(dir=cache_root)  # each way from an empty cache
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t0 = time.perf_counter()
                seg = pipeline.segment(mesh, models, category=category)
                seconds = time.perf_counter() - t0
            ids = truth_ids(truth_labels, truth.names, seg.label_names, category)
            row = (metrics.area_accuracy(mesh, seg.labels, ids), metrics.area_accuracy(mesh, seg.predicted, ids),
                   seconds)
            rows[way].append(row)
            line += f"   {way}: {row[0]:.4f} / {row[1]:.4f} / {row[2]:5.1f}"
        print(line, flush=True)
    prepare.CLUSTER_MIN_FACES = default_min
    shutil.rmtree(cache_root, ignore_errors=True)
    for way, got in rows.items():
        if got:
            print(f"mean over {len(got)}, {way}: cut {np.mean([r[0] for r in got]):.4f}, network "
                  f"{np.mean([r[1] for r in got]):.4f}, {np.mean([r[2] for r in got]):.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cold", metavar="MESH", help="cold `sfcn segment` of MESH, the --trees alternated")
    parser.add_argument("--trees", nargs="+", default=[str(ROOT)])
    parser.add_argument("--ways", metavar="MESH", help="the decimation ways on MESH, in this process")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--labels", nargs="+", metavar="CATEGORY/ID/LEVELS", help="subdivided PSB shapes")
    args = parser.parse_args()
    if args.cold:
        cold(args.cold, args.trees, args.rounds)
    if args.ways:
        ways(args.ways, args.rounds)
    if args.labels:
        labels(args.labels)
    if not (args.cold or args.ways or args.labels):
        parser.error("give --cold MESH, --ways MESH or --labels SHAPES")


if __name__ == "__main__":
    main()
