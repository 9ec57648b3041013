"""Time and peak memory of `sfcn segment` on big meshes, end to end, each in a fresh process with an empty
feature cache (cold): subdivided PSB meshes of about 100k, 300k, 1M and 2M triangles (bench/big_meshes.py,
made on demand under --dir), and the growth exponent of a log-log fit of time against faces.

Two runs per mesh:
- ``sfcn segment MESH -o OUT.ply --json`` (the command as a user runs it; the band cut from
  band.BAND_MIN_FACES): wall time, CPU time (user + system) and peak RSS of the process (os.wait4);
- the same steps in a child of this script (load, models, `pipeline.segment`, write), with each stage timed
  (repairs, simplification and the to_work map, features, pyramid, network, graph cut, writing), once with
  the band cut and, with --full, once with the full-resolution cut (``band=False``).

    .venv/bin/python bench/bench_big_meshes.py [--sizes 100k 300k 1m 2m] [--full] [--repeat 1]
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))


def run(args: list[str], cache: Path) -> tuple[str, float, float, float]:
    """(stdout, wall s, CPU s, peak RSS GB) of one fresh process."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), SFCN_CACHE_DIR=str(cache))
    started = time.perf_counter()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=out, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - started
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read().decode(), err.read().decode()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{stderr}")
    return stdout, wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1e6  # ru_maxrss: kB on Linux


def child(mesh_path: str, out_path: str, band: bool) -> None:
    """What `sfcn segment` does, each stage timed; prints one JSON line."""
    import warnings

    t = {"start": time.perf_counter()}
    from sfcn_core import pipeline, prepare
    from sfcn_core.labels import write_labels
    from sfcn_core.read_mesh import load_mesh

    seconds: dict[str, float] = {}

    def timed(module, name, key):
        func = getattr(module, name)

        def wrapper(*a, **k):
            t0 = time.perf_counter()
            try:
                return func(*a, **k)
            finally:
                seconds[key] = seconds.get(key, 0.0) + time.perf_counter() - t0
        setattr(module, name, wrapper)

    # the names prepare_mesh calls, as it imported them
    for name, key in (("merge_coincident_vertices", "merge"), ("orient_faces", "orient"),
                      ("normalise_placement", "placement"), ("denoise", "noise check"),
                      ("nearest_work_faces", "to_work"), ("work_mesh_for", "simplify+to_work"),
                      ("mesh_features", "features"), ("mesh_pyramid", "pyramid")):
        timed(prepare, name, key)
    seconds["imports"] = time.perf_counter() - t["start"]
    t0 = time.perf_counter()
    mesh = load_mesh(mesh_path)
    seconds["load mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    models = pipeline.load_models(None)
    seconds["load models"] = time.perf_counter() - t0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seg = pipeline.segment(mesh, models, band=band)
    seconds["network"] = seg.seconds["network"]
    seconds["graph cut"] = seg.seconds["graphcut"]
    t0 = time.perf_counter()
    write_labels(out_path, mesh, seg.labels, seg.label_names, seg.category)
    seconds["write"] = time.perf_counter() - t0
    seconds["simplify"] = seconds.pop("simplify+to_work") - seconds.get("to_work", 0.0)
    seconds["total"] = time.perf_counter() - t["start"]
    print(json.dumps({"faces": mesh.n_faces, "category": seg.category, "seconds": seconds,
                      "labels": np.bincount(seg.labels, minlength=len(seg.label_names)).tolist()}))


def fit(faces, values) -> float:
    """The exponent b of values ~ a * faces^b (least squares in log-log)."""
    return float(np.polyfit(np.log(faces), np.log(values), 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", nargs="+", default=["100k", "300k", "1m", "2m"])
    parser.add_argument("--dir", default="/work/.bigmeshes")
    parser.add_argument("--full", action="store_true", help="also the full-resolution cut, staged")
    parser.add_argument("--repeat", type=int, default=1, help="runs of the command per mesh (the fastest is kept)")
    parser.add_argument("--child", nargs=3, metavar=("MESH", "OUT", "BAND"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child[0], args.child[1], args.child[2] == "band")
        return
    import big_meshes

    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f} at the start")
    python = sys.executable
    rows = []
    with tempfile.TemporaryDirectory(dir=ROOT / ".tmp" if (ROOT / ".tmp").is_dir() else None) as tmp:
        tmp = Path(tmp)
        for size in args.sizes:
            mesh_path, _ = big_meshes.make(size, Path(args.dir))
            best = None
            for k in range(args.repeat):
                cache = tmp / f"cache_{size}_{k}"
                stdout, wall, cpu, rss = run([python, "-m", "sfcn_core.cli", "segment", str(mesh_path), "-o",
                                              str(tmp / "out.ply"), "--json"], cache)
                if best is None or wall < best[0]:
                    best = (wall, cpu, rss, json.loads(stdout))
            wall, cpu, rss, report = best
            rows.append((report["faces"], wall, cpu, rss))
            print(f"\n{mesh_path.name}: {report['faces']:,} faces, sfcn segment {wall:.1f} s wall, {cpu:.1f} s CPU, "
                  f"peak RSS {rss:.2f} GB (load average {os.getloadavg()[0]:.1f}); its seconds "
                  + ", ".join(f"{k} {v:.2f}" for k, v in report["seconds"].items()), flush=True)
            for mode in ("band", "full") if args.full else ("band",):
                stdout, wall, cpu, rss = run([python, __file__, "--child", str(mesh_path), str(tmp / f"{mode}.ply"),
                                              mode], tmp / f"cache_{size}_{mode}")
                staged = json.loads(stdout)
                print(f"  staged, {mode:4s} cut: {wall:.1f} s wall, {cpu:.1f} s CPU, {rss:.2f} GB: "
                      + ", ".join(f"{k} {v:.2f}" for k, v in staged["seconds"].items()), flush=True)
    if len(rows) >= 2:
        faces, wall, cpu, rss = map(np.array, zip(*rows))
        print(f"\ngrowth exponent (log-log fit over {len(rows)} sizes): wall {fit(faces, wall):.2f}, "
              f"CPU {fit(faces, cpu):.2f}, peak RSS {fit(faces, rss):.2f}")


if __name__ == "__main__":
    main()
