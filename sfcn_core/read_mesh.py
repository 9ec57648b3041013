"""`load_mesh`, the one entry point that reads a mesh file of any supported format into a `Mesh`.

It checks the path and suffix, then hands the bytes to the format's reader (`read_off`, `read_ply`,
`read_obj`) or the file to trimesh (STL, GLB, glTF, whose split vertices it joins).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .mesh import MESH_SUFFIXES, Mesh, MeshError, from_arrays
from .read_obj import read_obj
from .read_off import read_off
from .read_ply import read_ply
from .repair import merge_coincident_vertices


def _read_with_trimesh(path: Path, where: str, suffix: str):
    import trimesh  # imported here: it is slow to import and only these formats need it

    try:
        loaded = trimesh.load(str(path), process=False, force="mesh")
        vertices = np.asarray(loaded.vertices, dtype=np.float64)
        faces = np.asarray(loaded.faces)
    except MeshError:
        raise
    except Exception as exc:  # trimesh raises many kinds; all mean the same to the user
        raise MeshError(f"{where}: cannot read the file as {suffix[1:].upper()} "
                        f"({type(exc).__name__}: {exc})") from None
    if faces.size == 0:
        raise MeshError(f"{where}: the file has no faces")
    return vertices, faces


def mesh_files(folder) -> list[Path]:
    """Every file below ``folder`` (recursively) with a suffix of `MESH_SUFFIXES`, any case, sorted by path;
    hidden files and everything in hidden folders below ``folder`` are left out (an atomic write's temporary
    `.<name>.part`, a `.cache/`)."""
    folder = Path(folder)
    return sorted(
        f for f in folder.rglob("*")
        if f.suffix.lower() in MESH_SUFFIXES and f.is_file()
        and not any(part.startswith(".") for part in f.relative_to(folder).parts)
    )


_READERS = {".off": read_off, ".ply": read_ply, ".obj": read_obj}  # the rest go through trimesh


def load_mesh(path) -> Mesh:
    """Read OFF, OBJ, PLY, STL, GLB or glTF into a `Mesh`.

    OFF, PLY and OBJ polygons are fan-triangulated around their first corner (`mesh.from_polygons`) and
    `source_face` maps each triangle to its face in the file; every face of the file is kept, degenerate or
    duplicated ones too. A PLY's triangle strips (`read_ply.read_ply`) give one source face per strip.
    STL, GLB and glTF are read by trimesh and their coincident vertices merged
    (`merge_coincident_vertices`: STL stores each triangle's corners apart), so triangles that touch share
    edges.

    Raises `MeshError` naming the file for anything unreadable: missing, empty, unsupported suffix, not a
    mesh, no faces, NaN/inf coordinates, indices out of range."""
    path = Path(path)
    where = str(path)
    if not path.exists():
        raise MeshError(f"{where}: no such file")
    if path.is_dir():
        raise MeshError(f"{where}: is a folder, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"{where}: unsupported format '{suffix}' (supported: {', '.join(MESH_SUFFIXES)})")
    try:
        data = path.read_bytes() if suffix in _READERS else None
        empty = path.stat().st_size == 0
    except OSError as exc:
        raise MeshError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    if empty:
        raise MeshError(f"{where}: the file is empty")
    if suffix not in _READERS:
        vertices, faces = _read_with_trimesh(path, where, suffix)
        return merge_coincident_vertices(from_arrays(vertices, faces, path=where))
    with np.errstate(over="ignore", invalid="ignore"):  # out-of-range numbers become inf/NaN, caught by the readers
        return _READERS[suffix](data, where)
