"""The mesh sets `bench_category.py` measures the automatic category on: each a list of `Case(name, load,
expected)` where ``load()`` makes the `Mesh` (read or built on demand) and ``expected`` is the category it
should get, or None for a mesh that fits none of the model's categories (its choice should not be
confident).

  psb        the development set as it is (the bundled model trained on all of it: an upper bound),
  variants   PSB shapes changed the ways files from elsewhere differ: decimated to 1,500 and 600
             triangles, subdivided once, remeshed (decimated to a quarter, then subdivided), vertex noise
             (0.3% of the diagonal), turned at random,
  human      SCAPE and FAUST humans (../shared/data/human_other: other sources, poses and resolution),
  chairs, vases  COSEG's (MeshCNN's 1,000-triangle versions; other sources),
  aliens     COSEG's aliens: humanoid-ish, but no PSB category; reported apart (neither right nor wrong),
  none       shapes of no PSB category: trimesh primitives (box, capsule, torus, ...) and random blobs.
"""
from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sfcn_core.mesh import Mesh, from_arrays  # noqa: E402
from sfcn_core.prepare import subdivide  # noqa: E402
from sfcn_core.read_mesh import load_mesh  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
VARIANT_KINDS = ("decimated1500", "decimated600", "subdivided", "remeshed", "noised", "rotated")


@dataclass(frozen=True)
class Case:
    name: str
    load: Callable[[], Mesh]
    expected: str | None


def _every(items: list, n: int | None) -> list:
    """``n`` of ``items`` spread evenly (all when n is None or not smaller)."""
    if n is None or n >= len(items):
        return items
    return [items[int(k)] for k in np.linspace(0, len(items) - 1, n).round()]


def _ids(folder: Path, pattern: str) -> list[Path]:
    def natural(p: Path):
        return (len(p.stem), p.stem)
    return sorted(folder.glob(pattern), key=natural)


def psb(per_category: int | None = None) -> list[Case]:
    cases = []
    for folder in sorted(p for p in (DATA / "psb").iterdir() if p.is_dir()):
        for path in _every(_ids(folder, "*.off"), per_category):
            cases.append(Case(f"{folder.name}/{path.stem}", lambda p=path: load_mesh(p), folder.name))
    return cases


def decimated(mesh: Mesh, faces: int) -> Mesh:
    import fast_simplification

    points, tri = fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=1 - faces / mesh.n_faces)
    return from_arrays(np.asarray(points, dtype=np.float64), np.asarray(tri, dtype=np.int64).reshape(-1, 3))


def variant(mesh: Mesh, kind: str, seed: int = 0) -> Mesh:
    """One of `VARIANT_KINDS` of ``mesh``."""
    rng = np.random.default_rng(seed)
    if kind == "decimated1500":
        return decimated(mesh, 1500)
    if kind == "decimated600":
        return decimated(mesh, 600)
    if kind == "subdivided":
        return subdivide(mesh)
    if kind == "remeshed":
        return subdivide(decimated(mesh, mesh.n_faces // 4))
    if kind == "noised":
        diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
        return from_arrays(mesh.vertices + rng.normal(scale=0.003 * diag, size=mesh.vertices.shape), mesh.faces)
    if kind == "rotated":
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        return from_arrays(mesh.vertices @ (q * np.sign(np.linalg.det(q))), mesh.faces)
    raise ValueError(f"unknown variant {kind!r}")


def variants(per_category: int = 1, kinds=VARIANT_KINDS) -> list[Case]:
    cases = []
    for base in psb(per_category):
        for k, kind in enumerate(kinds):
            load = lambda b=base, kd=kind, s=k: variant(b.load(), kd, s)  # noqa: E731
            cases.append(Case(f"{base.name}~{kind}", load, base.expected))
    return cases


def human(n: int | None = None) -> list[Case]:
    paths = _every(_ids(DATA / "human_other" / "Human", "*.obj"), n)
    return [Case(f"human_other/{p.stem}", lambda p=p: load_mesh(p), "Human") for p in paths]


def coseg(which: str, expected: str | None, n: int | None = None) -> list[Case]:
    paths = _every(_ids(DATA / "coseg" / which / "shapes", "*.obj"), n)
    return [Case(f"coseg/{which}/{p.stem}", lambda p=p: load_mesh(p), expected) for p in paths]


def _trimesh(make) -> Callable[[], Mesh]:
    def load():
        t = make()
        return from_arrays(np.asarray(t.vertices, dtype=np.float64), np.asarray(t.faces, dtype=np.int64))
    return load


def _blob(seed: int):
    """An icosphere pushed in and out by a few random low-frequency bumps: a lumpy potato."""
    import trimesh

    def make():
        sphere = trimesh.creation.icosphere(subdivisions=5)
        rng = np.random.default_rng(seed)
        v = sphere.vertices
        radius = np.ones(len(v))
        for _ in range(6):
            centre = rng.normal(size=3)
            centre /= np.linalg.norm(centre)
            radius += rng.uniform(-0.4, 0.6) * np.exp(-((v - centre) ** 2).sum(axis=1) / rng.uniform(0.1, 0.5))
        return trimesh.Trimesh(v * radius[:, None], sphere.faces)
    return make


def none() -> list[Case]:
    import trimesh
    from trimesh import creation

    def toy_car():  # a body, a cabin and four wheels, as separate parts (no boolean union)
        body = creation.box((4, 1.8, 0.8)).subdivide().subdivide().subdivide()
        cabin = creation.box((2, 1.6, 0.7)).subdivide().subdivide().subdivide()
        cabin.apply_translation((-0.3, 0, 0.75))
        parts = [body, cabin]
        for x in (-1.3, 1.3):
            for y in (-0.95, 0.95):
                wheel = creation.cylinder(0.45, 0.3, sections=48)
                wheel.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
                wheel.apply_translation((x, y, -0.4))
                parts.append(wheel.subdivide())
        return trimesh.util.concatenate(parts)

    makers = {
        "box": lambda: creation.box((1, 1, 1)).subdivide().subdivide().subdivide(),
        "slab": lambda: creation.box((3, 2, 0.3)).subdivide().subdivide().subdivide(),
        "capsule": lambda: creation.capsule(height=2.0, radius=0.5, count=[64, 64]),
        "torus": lambda: creation.torus(1.0, 0.3, major_sections=96, minor_sections=48),
        "sphere": lambda: creation.icosphere(subdivisions=5),
        "cylinder": lambda: creation.cylinder(0.5, 3.0, sections=64).subdivide().subdivide(),
        "cone": lambda: creation.cone(1.0, 2.0, sections=64).subdivide().subdivide(),
        "washer": lambda: creation.annulus(0.5, 1.0, 0.4, sections=64).subdivide().subdivide(),
        "toy_car": toy_car,
        **{f"blob{s}": _blob(s) for s in range(4)},
    }
    return [Case(f"none/{name}", _trimesh(make), None) for name, make in makers.items()]
