"""Big test meshes made from real PSB shapes by midpoint subdivision (`prepare.subdivide`, each triangle
into 4), optionally with vertex noise, written as binary PLY with their ground truth per face (.npy).

    .venv/bin/python bench/big_meshes.py [--out /work/.bigmeshes]

Each subdivided triangle keeps its PSB triangle's label, so the ground truth is exact on the surface. The
files are big (tens of MB): they are made on demand and never committed.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PSB = ROOT.parent / "shared" / "data" / "psb"
# name: (PSB category, id, subdivisions, noise as a share of the mean edge length)
SIZES = {
    "100k": ("Teddy", 177, 1, 0.0),      # 25,082 x 4 = 100,328 faces
    "300k": ("Vase", 380, 2, 0.0),       # 18,708 x 16 = 299,328
    "1m": ("Ant", 90, 3, 0.0),           # 15,750 x 64 = 1,008,000
    "1m_noisy": ("Ant", 90, 3, 0.05),
    "2m": ("Human", 20, 3, 0.0),         # 31,396 x 64 = 2,009,344
}


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A plain binary little-endian PLY of triangles (float32 vertices, int32 corners)."""
    row = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
    rows = np.empty(len(faces), dtype=row)
    rows["n"] = 3
    rows["v"] = faces
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    tmp = path.with_suffix(".part")
    with open(tmp, "wb") as f:
        f.write(header.encode())
        f.write(np.ascontiguousarray(vertices, dtype="<f4").tobytes())
        f.write(rows.tobytes())
    tmp.replace(path)


def make(name: str, out: Path) -> tuple[Path, Path]:
    """(mesh file, truth file) of ``name`` in SIZES, made when missing."""
    from sfcn_core.labels import read_labels
    from sfcn_core.prepare import subdivide
    from sfcn_core.read_mesh import load_mesh

    category, shape_id, levels, noise = SIZES[name]
    mesh_path, truth_path = out / f"{category}_{shape_id}_{name}.ply", out / f"{category}_{shape_id}_{name}_truth.npy"
    if mesh_path.exists() and truth_path.exists():
        return mesh_path, truth_path
    source = PSB / category / f"{shape_id}.off"
    mesh = load_mesh(source)
    truth = read_labels(source.with_name(f"{shape_id}_labels.txt"), mesh).labels
    for _ in range(levels):
        mesh = subdivide(mesh)
        truth = np.tile(truth, 4)  # subdivide's children: four blocks, each in the parent order
    vertices = mesh.vertices
    if noise:
        rng = np.random.default_rng(0)
        edge = float(np.linalg.norm(vertices[mesh.edges[:, 0]] - vertices[mesh.edges[:, 1]], axis=1).mean())
        vertices = vertices + rng.normal(scale=noise * edge, size=vertices.shape)
    out.mkdir(parents=True, exist_ok=True)
    write_ply(mesh_path, vertices, mesh.faces)
    np.save(truth_path, truth.astype(np.int16))
    return mesh_path, truth_path


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="/work/.bigmeshes")
    parser.add_argument("names", nargs="*", default=list(SIZES))
    args = parser.parse_args()
    for name in args.names:
        mesh_path, _ = make(name, Path(args.out))
        print(mesh_path, f"{mesh_path.stat().st_size / 1e6:.0f} MB")


if __name__ == "__main__":
    main()
