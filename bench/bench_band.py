"""The band cut (`sfcn_core.band.band_cut`: the work mesh's cut carried back, a band around its boundaries
re-cut at full resolution) against the full-resolution cut (`graphcut.Refiner`, what `pipeline.segment`
does below `band.BAND_MIN_FACES`), on real PSB meshes (the band path forced on them) and on subdivided
copies (bench/big_meshes.py): label agreement (area-weighted), area-weighted and per-face accuracy of both
against ground truth, and the time of each cut. The bundled models, the category given.

    .venv/bin/python bench/bench_band.py [--per-category 2] [--rings 1 2 3] [--big 300k 1m]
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

from sfcn_core import band, graphcut, metrics  # noqa: E402
from sfcn_core.evaluate import truth_ids  # noqa: E402
from sfcn_core.labels import read_labels  # noqa: E402
from sfcn_core.pipeline import load_models, segment  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

PSB = ROOT.parent / "shared" / "data" / "psb"


def compare(mesh, truth_labels, truth_names, category, models, rings_list):
    """{"faces", "full_s", "full_acc", "full_face", per rings: (agreement, acc, face acc, seconds, band share)}."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seg = segment(mesh, models, category=category, graphcut=False)
    p = seg.prepared
    truth = truth_ids(truth_labels, truth_names, seg.label_names, category)
    t0 = time.perf_counter()
    full = graphcut.Refiner(p.mesh, seg.probabilities, label_costs=seg.label_costs).refine(seg.smoothness)
    row = {"faces": mesh.n_faces, "full_s": time.perf_counter() - t0,
           "full_acc": metrics.area_accuracy(mesh, full, truth), "full_face": metrics.face_accuracy(full, truth)}
    for rings in rings_list:
        t0 = time.perf_counter()
        cut = band.band_cut(p.mesh, p.work_mesh, p.to_work, seg.probabilities, seg.smoothness, seg.label_costs, rings)
        seconds = time.perf_counter() - t0
        agree = float(mesh.face_areas[cut.labels == full].sum() / mesh.total_area)
        row[rings] = (agree, metrics.area_accuracy(mesh, cut.labels, truth), metrics.face_accuracy(cut.labels, truth),
                      seconds, float(cut.band.mean()))
    row["carried_acc"] = metrics.area_accuracy(mesh, cut.carried, truth)
    return row


def psb_shapes(per_category: int):
    for category in sorted(d.name for d in PSB.iterdir() if d.is_dir()):
        files = sorted((PSB / category).glob("*.off"), key=lambda f: int(f.stem))[:per_category]
        for f in files:
            yield category, f, f.with_name(f"{f.stem}_labels.txt")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--per-category", type=int, default=2)
    parser.add_argument("--rings", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--big", nargs="*", default=[], help="bench/big_meshes.py names (made when missing)")
    parser.add_argument("--big-dir", default="/work/.bigmeshes")
    args = parser.parse_args()
    models = load_models(None)
    rows = []
    print(f"{'shape':24s} {'faces':>8s} {'full acc':>8s} " + " ".join(
        f"{'r' + str(r) + ' agree/acc/face/s/band':>34s}" for r in args.rings) + f" {'full s':>7s}", flush=True)

    def show(name, row):
        print(f"{name:24s} {row['faces']:8d} {row['full_acc']:8.4f} " + " ".join(
            f"{a:8.4f} {b:7.4f} {c:7.4f} {s:5.2f} {w:4.2f}" for a, b, c, s, w in (row[r] for r in args.rings))
            + f" {row['full_s']:7.2f}", flush=True)

    for category, mesh_file, label_file in psb_shapes(args.per_category):
        mesh = load_mesh(mesh_file)
        truth = read_labels(label_file, mesh)
        row = compare(mesh, truth.labels, truth.names, category, models, args.rings)
        rows.append(row)
        show(f"{category}/{mesh_file.stem}", row)
    if rows:
        print(f"{'mean over ' + str(len(rows)) + ' PSB':24s} {'':8s} {np.mean([r['full_acc'] for r in rows]):8.4f} "
              + " ".join(f"{np.mean([r[k][0] for r in rows]):8.4f} {np.mean([r[k][1] for r in rows]):7.4f} "
                         f"{np.mean([r[k][2] for r in rows]):7.4f} {np.mean([r[k][3] for r in rows]):5.2f} "
                         f"{np.mean([r[k][4] for r in rows]):4.2f}" for k in args.rings)
              + f" {np.mean([r['full_s'] for r in rows]):7.2f}   full per face "
              f"{np.mean([r['full_face'] for r in rows]):.4f}, carried (no band) "
              f"{np.mean([r['carried_acc'] for r in rows]):.4f}")
    if args.big:
        import big_meshes

        for name in args.big:
            mesh_path, truth_path = big_meshes.make(name, Path(args.big_dir))
            category, shape_id, _, _ = big_meshes.SIZES[name]
            source = PSB / category / f"{shape_id}.off"
            names = read_labels(source.with_name(f"{shape_id}_labels.txt"), load_mesh(source)).names
            mesh = load_mesh(mesh_path)
            row = compare(mesh, np.load(truth_path).astype(np.int64), names, category, models, args.rings)
            show(mesh_path.stem, row)
            print(f"{'':24s} full per face {row['full_face']:.4f}, carried (no band) {row['carried_acc']:.4f}")


if __name__ == "__main__":
    main()
