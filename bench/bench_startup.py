"""What a fresh process pays before and while it segments one mesh: `sfcn segment MESH -o OUT --json` in a new
process with an empty feature cache (process wall and its "load" stage), and the viewer's compute process
(from a new `app.compute.ComputeClient` to its answer to a ping, then the first Segment of the mesh).

With ``--before DIR`` (another checkout, e.g. ``git worktree add .tmp/before REV``) every measurement
alternates between that checkout and this one, run by the same interpreter, so the two can be compared on a
machine whose speed drifts.

    .venv/bin/python bench/bench_startup.py [--mesh resources/samples/human_9.off ...] [--runs 3] [--before DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_COMPUTE = """
import sys, time
from app import compute
from sfcn_core.read_mesh import load_mesh

if __name__ == "__main__":
    mesh = load_mesh(sys.argv[1])
    t0 = time.perf_counter()
    client = compute.ComputeClient()
    client.warm_up()
    t1 = time.perf_counter()
    seg = compute.segment(client, mesh, None)
    t2 = time.perf_counter()
    client.close()
    print(t1 - t0, t2 - t1, seg.category)
"""


def _run(root: Path, args: list[str], cache: str) -> tuple[float, str]:
    env = dict(os.environ, PYTHONPATH=str(root), SFCN_CACHE_DIR=cache)
    started = time.perf_counter()
    done = subprocess.run([sys.executable, *args], cwd=root, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{root}: {' '.join(args)} failed:\n{done.stderr[-2000:]}")
    return wall, done.stdout


def segment_once(root: Path, mesh: Path) -> str:
    with tempfile.TemporaryDirectory(dir=ROOT / ".tmp") as cache:
        wall, out = _run(root, ["-m", "sfcn_core.cli", "segment", str(mesh), "-o", f"{cache}/out.ply", "--json"],
                         cache)
    seconds = json.loads(out)["seconds"]
    return f"sfcn segment {wall:.2f} s (load stage {seconds['load']:.2f} s, total {seconds['total']:.2f} s)"


def compute_once(root: Path, mesh: Path) -> str:
    with tempfile.TemporaryDirectory(dir=ROOT / ".tmp") as cache:
        script = Path(cache) / "compute_start.py"
        script.write_text(_COMPUTE)
        _, out = _run(root, [str(script), str(mesh)], cache)
    ready, first, category = out.split()
    return f"compute process ready {float(ready):.2f} s, first Segment {float(first):.2f} s ({category})"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mesh", nargs="+", default=[str(ROOT / "resources" / "samples" / "human_9.off")])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--before", help="another checkout to alternate with")
    args = parser.parse_args(argv)
    (ROOT / ".tmp").mkdir(exist_ok=True)
    roots = [("before", Path(args.before).resolve())] if args.before else []
    roots.append(("this", ROOT))
    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at the start")
    for mesh in map(Path, args.mesh):
        mesh = mesh.resolve()
        for k in range(args.runs):
            for name, root in roots:
                print(f"{mesh.name} run {k + 1} {name}: {segment_once(root, mesh)}", flush=True)
        for k in range(args.runs):
            for name, root in roots:
                print(f"{mesh.name} run {k + 1} {name}: {compute_once(root, mesh)}", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
