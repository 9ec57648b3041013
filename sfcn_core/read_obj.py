"""Wavefront OBJ files: vertices and faces read with numpy into a `Mesh` (texture, normal and material lines
are ignored)."""
from __future__ import annotations

import numpy as np

from .mesh import Mesh, MeshError, from_polygons, running_count
from .read_text import Tokens, as_indices, parse_numbers, ranks


def read_obj(data: bytes, where: str) -> Mesh:
    """The `Mesh` of an OBJ file's bytes: 'v x y z' and 'f a b c ...' lines (corners 'i', 'i/t', 'i//n',
    'i/t/n'; negative indices count back from the last vertex defined), fan-triangulated by
    `mesh.from_polygons`. Other lines (vt, vn, g, usemtl, ...) are ignored; faces keep file order. Raises
    `MeshError` starting with ``where``."""
    tok = Tokens(data, comment=ord("#"))
    if len(tok) == 0:
        raise MeshError(f"{where}: the file has no data (only blanks or comments)")
    line_first, line_size = tok.lines()
    head_len = tok.end[line_first] - tok.start[line_first]
    head_char = tok.chars[tok.start[line_first]]
    is_v = (head_len == 1) & (head_char == ord("v"))
    is_f = (head_len == 1) & (head_char == ord("f"))
    if not is_f.any():
        raise MeshError(f"{where}: the file has no faces")
    v_first, v_size = line_first[is_v] + 1, line_size[is_v] - 1
    f_first, f_size = line_first[is_f] + 1, line_size[is_f] - 1
    if v_size.size and v_size.min() < 3:
        bad = int(np.flatnonzero(v_size < 3)[0])
        raise MeshError(f"{where}: vertex {bad} has {int(v_size[bad])} coordinates, expected 3")
    # keep only the numbers wanted: x y z of v lines, and the vertex index (before any '/') of f corners
    v_tok = (v_first[:, None] + np.arange(3)).reshape(-1)
    f_tok = np.repeat(f_first, f_size) + ranks(f_size)
    wanted = np.sort(np.r_[v_tok, f_tok])
    chars = tok.chars.copy()
    delta = np.zeros(chars.size + 1, dtype=np.int64)
    np.add.at(delta, tok.start[wanted], 1)
    np.add.at(delta, tok.end[wanted], -1)
    keep = np.cumsum(delta[:-1]) > 0
    # drop '/t/n' after a corner's vertex index: from a token's first slash to its end
    slash = chars == ord("/")
    if slash.any():
        starts = np.zeros(chars.size, dtype=np.int64)
        starts[tok.start] = 1
        token_of_char = np.cumsum(starts) - 1
        slashes = running_count(slash)
        before = slashes[tok.start] - slash[tok.start]
        inside = token_of_char >= 0
        keep &= ~(inside & ((slashes - before[np.maximum(token_of_char, 0)]) > 0))
    chars[~keep] = 32
    values = parse_numbers(chars.tobytes().decode("latin-1"), wanted.size, where, "the v and f lines")
    value_of = np.empty(len(tok), dtype=np.float64)
    value_of[wanted] = values
    vertices = value_of[v_tok].reshape(-1, 3)
    written = as_indices(value_of[f_tok], where, "the face lines")
    # OBJ counts from 1 (so 0 is out of range); negative indices count back from the vertices defined so far
    v_before = np.searchsorted(line_first[is_v], np.repeat(line_first[is_f], f_size))
    corners = np.where(written < 0, written + v_before, written - 1)
    return from_polygons(vertices, corners, f_size, path=where)
