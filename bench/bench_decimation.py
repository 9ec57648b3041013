"""Decimation of big meshes (issue #21): two benches, each printing its figures.

Cold A/B: `sfcn segment MESH -o OUT.ply --json` in a fresh process with an emptied feature cache, for each
code tree given (a checkout or a `git archive` copy of another commit, e.g. main), the trees alternated
for ``--rounds`` rounds so that both see the same machine load; wall, CPU (user + system, children such as
the decimation helper included) and peak RSS by os.wait4, and the load average around each run:

    .venv/bin/python bench/bench_decimation.py --cold /work/.bigmeshes/Ant_90_1m.ply --trees OLD_TREE . [--rounds 3]

Ways (this tree, in one process): the placed mesh (merged, oriented, placed as `prepare_mesh` does)
decimated to 4,000 faces by one fast_simplification call, by `prepare.decimate_in_pieces` without the
helper process and with it; wall and CPU here and in the helper:

    .venv/bin/python bench/bench_decimation.py --ways /work/.bigmeshes/Ant_90_1m.ply [--rounds 3]

The big meshes are made by bench/big_meshes.py.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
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
    import fast_simplification

    from sfcn_core import prepare
    from sfcn_core.read_mesh import load_mesh
    from sfcn_core.repair import merge_coincident_vertices, normalise_placement, orient_faces

    mesh = normalise_placement(orient_faces(merge_coincident_vertices(load_mesh(mesh_path))))

    def children() -> float:
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    for _ in range(rounds):
        for way in ("one call", "halves alone", "halves + helper"):
            wall, cpu, helper = time.perf_counter(), time.process_time(), children()
            if way == "one call":
                fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=1 - 4000 / mesh.n_faces,
                                             agg=7.0)
            else:
                prepare.decimate_in_pieces(mesh, 4000, 7.0, helper=way.endswith("helper"))
            print(f"{way:16s} wall {time.perf_counter() - wall:.2f} s, CPU {time.process_time() - cpu:.2f} s here "
                  f"+ {children() - helper:.2f} s in the helper, load average {os.getloadavg()[0]:.1f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cold", metavar="MESH", help="cold `sfcn segment` of MESH, the --trees alternated")
    parser.add_argument("--trees", nargs="+", default=[str(ROOT)])
    parser.add_argument("--ways", metavar="MESH", help="the decimation ways on MESH, in this process")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if args.cold:
        cold(args.cold, args.trees, args.rounds)
    if args.ways:
        ways(args.ways, args.rounds)
    if not (args.cold or args.ways):
        parser.error("give --cold MESH or --ways MESH")


if __name__ == "__main__":
    main()
