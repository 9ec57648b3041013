"""Meshes per minute of `sfcn segment` over a folder of PSB meshes, four ways: one call per mesh (a new
process each, as before batches), one batch process (`sfcn segment FOLDER -o OUTDIR`), `--workers 2`, and a
local two-worker Dask cluster (`dask scheduler` + 2 `dask worker --nthreads 1`, `--scheduler`). The bundled
models; each way gets an empty feature cache of its own, so none reads another's work. The cluster's start
(until both workers have registered) is timed apart; its workers import the library and load the models
on their first mesh, inside the timed batch, as a fresh cluster does.

    .venv/bin/python bench/bench_batch.py [--meshes 24] [--ways call batch workers dask]
"""
from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).with_name("dask")


def _pick(data: Path, n: int) -> list[Path]:
    """n PSB meshes, round-robin over the categories (the first of each, then the second, ...)."""
    per_category = [sorted(c.glob("*.off"), key=lambda p: int(p.stem)) for c in sorted(data.iterdir()) if c.is_dir()]
    picked = []
    for k in range(max(map(len, per_category))):
        picked += [files[k] for files in per_category if k < len(files)]
    return picked[:n]


def _sfcn(*args, cache: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT), SFCN_CACHE_DIR=str(cache))
    done = subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"sfcn {' '.join(map(str, args))} failed:\n{done.stderr}")


def _cluster(tmp: Path, cache: Path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(ROOT), SFCN_CACHE_DIR=str(cache))
    address = f"tcp://127.0.0.1:{port}"
    logs = [tmp / "scheduler.log", tmp / "worker0.log", tmp / "worker1.log"]
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=env, stdout=open(logs[0], "wb"), stderr=subprocess.STDOUT)]
    procs += [subprocess.Popen([str(DASK), "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-nanny",
                                "--memory-limit", "4GB", "--host", "127.0.0.1", "--no-dashboard"],
                               env=env, stdout=open(log, "wb"), stderr=subprocess.STDOUT) for log in logs[1:]]
    while sum("Registered to:" in log.read_text() for log in logs[1:]) < 2:
        if any(p.poll() is not None for p in procs):
            raise SystemExit("the Dask cluster did not start: " + logs[1].read_text())
        time.sleep(0.1)
    return address, procs


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "psb"))
    parser.add_argument("--meshes", type=int, default=24)
    parser.add_argument("--ways", nargs="+", default=["call", "batch", "workers", "dask"],
                        choices=["call", "batch", "workers", "dask"])
    args = parser.parse_args()
    files = _pick(Path(args.data), args.meshes)
    faces = [int(f.read_text().split(None, 3)[2]) for f in files]  # OFF: "OFF V F E"
    print(f"{len(files)} PSB meshes, {min(faces)}-{max(faces)} faces (median {sorted(faces)[len(faces) // 2]}), "
          f"{os.cpu_count()} cores")
    with tempfile.TemporaryDirectory(dir=ROOT / ".tmp" if (ROOT / ".tmp").is_dir() else None) as tmp:
        tmp = Path(tmp)
        folder = tmp / "meshes"
        for f in files:
            (folder / f.parent.name).mkdir(parents=True, exist_ok=True)
            shutil.copy(f, folder / f.parent.name / f.name)
        for way in args.ways:
            cache, out = tmp / f"cache_{way}", tmp / f"out_{way}"
            procs, extra = [], ""
            if way == "dask":
                started = time.perf_counter()
                address, procs = _cluster(tmp, cache)
                extra = f" (cluster start {time.perf_counter() - started:.1f} s, not counted)"
            started = time.perf_counter()
            try:
                if way == "call":
                    for f in sorted(folder.rglob("*.off")):
                        _sfcn("segment", f, "-o", out / f.parent.name / f"{f.stem}.ply", cache=cache)
                elif way == "batch":
                    _sfcn("segment", folder, "-o", out, cache=cache)
                elif way == "workers":
                    _sfcn("segment", folder, "-o", out, "--workers", 2, cache=cache)
                else:
                    _sfcn("segment", folder, "-o", out, "--scheduler", address, cache=cache)
            finally:
                for p in procs:
                    p.terminate()
                    p.wait()
            seconds = time.perf_counter() - started
            assert len(list(out.rglob("*.ply"))) == len(files)
            print(f"{way:8s} {seconds:7.1f} s  {60 * len(files) / seconds:5.1f} meshes/min  "
                  f"{seconds / len(files):5.2f} s/mesh{extra}", flush=True)


if __name__ == "__main__":
    main()
