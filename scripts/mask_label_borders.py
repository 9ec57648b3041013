"""Copy a labelled dataset with the triangles near its part boundaries left unlabelled, as labelled PLYs:
training data from another source whose boundaries are drawn a little differently from the model's own
(SCAPE/FAUST humans mapped to PSB's Human names: scripts/train_human_head.sh), so that only the parts'
interiors teach. The band is `sfcn_core.labels.border_band` (widths in units of sqrt(total area)).

    python scripts/mask_label_borders.py ../shared/data/human_other runs/human/data/masked \
        --width 0.03 --pair torso upperleg 0.08 [--only scape__ faust__]

Writes OUT/<Category>/<shape id>.ply for every labelled shape of SRC (`datasets.discover`), each written
atomically; an existing file is left alone unless --overwrite is given. Prints the masked share of area.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="a labelled dataset folder (any layout `datasets.discover` reads)")
    parser.add_argument("out", help="the folder to write <Category>/<id>.ply into")
    parser.add_argument("--width", type=float, required=True, help="band around every boundary, x sqrt(area)")
    parser.add_argument("--pair", nargs=3, action="append", default=[], metavar=("LABEL", "LABEL", "WIDTH"),
                        help="a wider band around the boundaries between these two labels (repeatable)")
    parser.add_argument("--only", nargs="+", default=[], metavar="PREFIX",
                        help="only the shapes whose id starts with one of these")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    from sfcn_core import datasets
    from sfcn_core.labels import border_band, read_labels, write_labelled_ply
    from sfcn_core.read_mesh import load_mesh

    pairs = {(x, y): float(w) for x, y, w in args.pair}
    shapes = [s for s in datasets.discover(args.source)
              if not args.only or any(s.shape_id.startswith(p) for p in args.only)]
    if not shapes:
        parser.error(f"no labelled shapes in {args.source}" + (f" starting with {args.only}" if args.only else ""))
    shares = []
    for shape in tqdm(shapes, desc="masking"):
        path = Path(args.out) / shape.category / f"{shape.shape_id}.ply"
        mesh = load_mesh(shape.mesh_path)
        labels = read_labels(shape.label_path, mesh, seg_base=shape.seg_base)
        band = border_band(mesh, labels, args.width, pairs)
        shares.append(float(mesh.face_areas[band].sum() / mesh.total_area))
        if path.exists() and not args.overwrite:
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        write_labelled_ply(path, mesh, np.where(band, -1, labels.labels), labels.names, category=shape.category)
    print(f"{len(shapes)} shapes into {args.out}: masked area median {np.median(shares):.3f} "
          f"(range {min(shares):.3f}-{max(shares):.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
