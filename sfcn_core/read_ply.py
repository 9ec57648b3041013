"""PLY files (Stanford), ASCII and binary: every element and property read with numpy, and the `Mesh` of
the faces and triangle strips."""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .mesh import Mesh, MeshError, from_arrays, from_polygons, running_count
from .read_text import Tokens, as_indices, ranks

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


class PlyHeader(NamedTuple):
    """A PLY header: ``format`` (ascii, binary_little_endian or binary_big_endian), ``elements`` in file order
    as (name, count, properties) with each property (name, list size type or None, item type) in numpy
    type codes, the ``comments`` (text after "comment"), and ``body_start``, the byte offset of the data."""
    format: str
    elements: list[tuple[str, int, list[tuple[str, str | None, str]]]]
    comments: list[str]
    body_start: int

    def element(self, name: str) -> tuple[int, list[tuple[str, str | None, str]]] | None:
        """(count, properties) of the first element called ``name``, or None."""
        return next(((count, props) for element, count, props in self.elements if element == name), None)


_HEADER_BYTES = 1 << 16  # a header longer than this is not a PLY anyone writes


def read_ply_header(path) -> PlyHeader:
    """The header of the PLY file ``path``, from its first bytes alone (the body is not read or checked).
    Raises MeshError naming the file when it cannot be read or is not a PLY this reader knows."""
    where = str(path)
    try:
        with open(path, "rb") as f:
            head = f.read(_HEADER_BYTES)
    except OSError as exc:
        raise MeshError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    return _ply_header(head, where)


def _ply_header(data: bytes, where: str) -> PlyHeader:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshError(f"{where}: not a PLY file (no 'ply' magic line or no 'end_header')")
    body_start = data.find(b"\n", end)
    body_start = len(data) if body_start < 0 else body_start + 1
    fmt, elements, comments = None, [], []
    for raw in data[:end].decode("latin-1").splitlines()[1:]:
        words = raw.split()
        if not words:
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "comment":
            comments.append(raw.strip()[len("comment") :].strip())
        elif words[0] == "element" and len(words) == 3:
            try:
                elements.append((words[1], int(words[2]), []))
            except ValueError:
                raise MeshError(f"{where}: PLY header line '{raw.strip()}' has a bad count") from None
        elif words[0] == "property" and elements:
            if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
                elements[-1][2].append((words[4], _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], None, _PLY_TYPES[words[1]]))
            else:
                raise MeshError(f"{where}: PLY header line '{raw.strip()}' is not a property this reader knows")
        elif words[0] in ("obj_info",):
            continue
        elif words[0] not in ("element", "property"):
            raise MeshError(f"{where}: PLY header line '{raw.strip()}' is not understood")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshError(f"{where}: PLY format '{fmt}' is not ascii, binary_little_endian or binary_big_endian")
    if any(count < 0 for _, count, _ in elements):
        raise MeshError(f"{where}: PLY header has a negative element count")
    return PlyHeader(fmt, elements, comments, body_start)


def read_ply_elements(path) -> tuple[dict[str, dict[str, np.ndarray]], list[str]]:
    """Every element and property of a PLY file, in file order, and its header comments.

    Returns ({element: {property: values}}, comments). A scalar property gives (N,) values; a list
    property gives a tuple (flat values (sum of sizes,), sizes (N,)). Raises MeshError naming the file."""
    path = Path(path)
    where = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    return _read_ply_data(data, where)


def _read_ply_data(data: bytes, where: str):
    fmt, elements, comments, body_start = _ply_header(data, where)
    if fmt == "ascii":
        return _ply_ascii(data[body_start:], elements, where), comments
    order = "<" if fmt == "binary_little_endian" else ">"
    return _ply_binary(memoryview(data)[body_start:], elements, order, where), comments


def _ply_ascii(body: bytes, elements, where: str):
    tok = Tokens(body)
    line_first, line_size = tok.lines()
    values = tok.numbers(0, len(tok), where, "the PLY data")
    out, row = {}, 0
    for name, count, props in elements:
        if row + count > line_first.size:
            raise MeshError(f"{where}: the file ends early: element '{name}' announces {count} rows")
        col = line_first[row : row + count].copy()
        end = col + line_size[row : row + count]
        row += count
        out[name] = {}
        for prop, size_type, item_type in props:
            if np.any(col >= end):
                raise MeshError(f"{where}: a '{name}' row has fewer values than its properties")
            if size_type is None:
                out[name][prop] = _cast(values[col], item_type, where, prop)
                col = col + 1
            else:
                sizes = as_indices(values[col], where, f"the '{prop}' sizes")
                if np.any(sizes < 0) or np.any(col + 1 + sizes > end):
                    raise MeshError(f"{where}: a '{name}' row has a '{prop}' list longer than its line")
                flat_at = np.repeat(col + 1, sizes) + ranks(sizes)
                out[name][prop] = (_cast(values[flat_at], item_type, where, prop), sizes)
                col = col + 1 + sizes
    return out


def _cast(values: np.ndarray, item_type: str, where: str, prop: str) -> np.ndarray:
    """ASCII PLY values (N,) float64 as the header's type; MeshError when an integer one does not fit."""
    dtype = np.dtype(item_type)
    if dtype.kind in "iu" and values.size:
        info = np.iinfo(dtype)
        if not np.all(np.isfinite(values)) or values.min() < info.min or values.max() > info.max:
            raise MeshError(f"{where}: property '{prop}' has a value out of range for its type {dtype.name}")
    return values.astype(dtype)


def _ply_binary(body: memoryview, elements, order: str, where: str):
    buf = np.frombuffer(body, dtype=np.uint8)
    out, pos = {}, 0
    for name, count, props in elements:
        if not props:  # an element without properties takes no bytes
            out[name] = {}
            continue
        if all(size_type is None for _, size_type, _ in props):
            dtype = np.dtype([(p, order + t) for p, _, t in props])
            nbytes = dtype.itemsize * count
            if pos + nbytes > buf.size:
                raise MeshError(f"{where}: the file ends early: element '{name}' needs {nbytes} bytes")
            rows = buf[pos : pos + nbytes].view(dtype) if count else np.zeros(0, dtype)
            out[name] = {p: rows[p].astype(t) for p, _, t in props}
            pos += nbytes
            continue
        uniform = _uniform_view(buf, pos, count, props, order)
        if uniform is not None:  # every list of every row as long as the first row's (all triangles)
            rows, n = uniform
            out[name] = {p: (rows[p].reshape(-1).astype(t), np.full(count, n[p], dtype=np.int64)) if p in n
                         else rows[p].astype(t) for p, _, t in props}
            pos += rows.nbytes
            continue
        row_start = _ply_row_starts(buf, pos, count, props, order, name, where)
        out[name] = {}
        col = row_start[:-1].copy()
        for prop, size_type, item_type in props:
            if size_type is None:
                out[name][prop] = _gather(buf, col, order + item_type)
                col = col + np.dtype(item_type).itemsize
            else:
                sizes = _gather(buf, col, order + size_type).astype(np.int64)
                col = col + np.dtype(size_type).itemsize
                item = np.dtype(item_type).itemsize
                at = np.repeat(col, sizes) + ranks(sizes) * item
                out[name][prop] = (_gather(buf, at, order + item_type), sizes)
                col = col + sizes * item
        pos = int(row_start[-1])
    return out


def _uniform_view(buf: np.ndarray, pos: int, count: int, props, order: str):
    """(rows, {list property: its size}) when every row of an element, from byte ``pos`` of buf, has
    lists of the first row's sizes: the rows as one structured array (a view of buf, no copy), each list a
    sub-array field; else None (mixed sizes, a file too short, no rows)."""
    fields, sizes, p = [], {}, pos
    for prop, size_type, item_type in props:
        if size_type is None:
            fields.append((prop, order + item_type))
            p += np.dtype(item_type).itemsize
            continue
        head = np.dtype(size_type).itemsize
        if count == 0 or p + head > buf.size:
            return None
        n = int(buf[p : p + head].view(order + size_type)[0])
        if n < 0:
            return None
        sizes[prop] = n
        fields += [(f"{prop} size", order + size_type), (prop, order + item_type, (n,))]  # no name has a space
        p += head + n * np.dtype(item_type).itemsize
    dtype = np.dtype(fields)
    if pos + dtype.itemsize * count > buf.size:
        return None
    rows = buf[pos : pos + dtype.itemsize * count].view(dtype)
    if not all(np.all(rows[f"{prop} size"] == n) for prop, n in sizes.items()):
        return None
    return rows, sizes


def _gather(buf: np.ndarray, offsets: np.ndarray, dtype: str) -> np.ndarray:
    """Values of ``dtype`` at byte offsets (N,) of buf (offsets are already checked to be in range)."""
    dt = np.dtype(dtype)
    if offsets.size == 0:
        return np.zeros(0, dt.newbyteorder("="))
    raw = buf[offsets[:, None] + np.arange(dt.itemsize)]
    return raw.reshape(-1).view(dt).astype(dt.newbyteorder("="))


def _ply_row_starts(buf, pos, count, props, order, name, where) -> np.ndarray:
    """(count + 1,) byte offsets of each row of an element with list properties, and its end.

    Usually every row has lists of one size (all triangles, all quads): that is checked with arrays. Rows
    of mixed sizes (triangles and quads in one binary file) need one pass over the rows."""
    fixed = []  # bytes before each list's size field, per property
    for _, size_type, item_type in props:
        fixed.append(np.dtype(size_type or item_type).itemsize)

    def row_size_at(p: int) -> int | None:
        size = 0
        for (_prop, size_type, item_type), head in zip(props, fixed):
            if size_type is None:
                size += head
                continue
            if p + size + head > buf.size:
                return None
            n = int(buf[p + size : p + size + head].view(order + size_type)[0])
            if n < 0:
                return None
            size += head + n * np.dtype(item_type).itemsize
        return size

    if count == 0:
        return np.array([pos], dtype=np.int64)
    if pos + count * sum(fixed) > buf.size:  # every row needs at least its scalars and list sizes
        raise MeshError(f"{where}: the file ends early: element '{name}' announces {count} rows")
    first = row_size_at(pos)
    if first is None:
        raise MeshError(f"{where}: the file ends early or is corrupt in element '{name}'")
    starts = pos + first * np.arange(count + 1, dtype=np.int64)
    if starts[-1] <= buf.size and _uniform_rows(buf, starts, props, fixed, order, first):
        return starts
    starts = np.empty(count + 1, dtype=np.int64)
    starts[0] = p = pos
    for i in range(count):  # mixed polygon sizes: each row's size depends on the one before
        size = row_size_at(p)
        if size is None or p + size > buf.size:
            raise MeshError(f"{where}: the file ends early or is corrupt in element '{name}' (row {i})")
        p += size
        starts[i + 1] = p
    return starts


def _uniform_rows(buf, starts, props, fixed, order, row_size) -> bool:
    """True when every row, read as if all lists had the first row's sizes, has exactly those sizes."""
    offset, col = 0, starts[:-1]
    for (_prop, size_type, item_type), head in zip(props, fixed):
        if size_type is not None:
            n0 = int(buf[col[0] + offset : col[0] + offset + head].view(order + size_type)[0])
            if not np.all(_gather(buf, col + offset, order + size_type) == n0):
                return False
            offset += head + n0 * np.dtype(item_type).itemsize
        else:
            offset += head
    return offset == row_size


def read_ply(data: bytes, where: str) -> Mesh:
    """The `Mesh` of a PLY file's bytes (ASCII or binary): the ``vertex`` element's x, y, z and the polygons of
    the ``face`` element (``vertex_indices`` or ``vertex_index``), fan-triangulated by `mesh.from_polygons`,
    and the triangle strips of a ``tristrips`` element (`_strip_triangles`), after the faces when a file has
    both. Each polygon and each strip is one source face, so a label file for a mesh of strips has one
    label per strip. Raises `MeshError` starting with ``where``."""
    elements, _ = _read_ply_data(data, where)
    vertex = elements.get("vertex")
    if vertex is None or not all(k in vertex and not isinstance(vertex[k], tuple) for k in "xyz"):
        raise MeshError(f"{where}: the PLY file has no vertex element with x, y, z")
    vertices = np.stack([vertex[k] for k in "xyz"], axis=1).astype(np.float64)
    faces, strips = _index_list(elements, "face"), _index_list(elements, "tristrips")
    if strips is None:
        if faces is None:
            raise MeshError(f"{where}: the file has no faces")
        corners, sizes = faces
        return from_polygons(vertices, as_indices(corners.astype(np.float64), where, "the face corners"), sizes,
                             path=where)
    if not np.all(np.isfinite(vertices)):  # before the strips' indices, as for polygons
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])
        raise MeshError(f"{where}: vertex {bad} has a NaN or infinite coordinate")
    ids = as_indices(strips[0].astype(np.float64), where, "the triangle strips")
    triangles, strip, n_strips = _strip_triangles(ids, strips[1], vertices.shape[0], where)
    if faces is None:
        if triangles.size == 0:
            raise MeshError(f"{where}: the file has no faces (its triangle strips hold no triangle)")
        return from_arrays(vertices, triangles, path=where, source_face=strip, n_source_faces=n_strips)
    corners, sizes = faces
    polygons = from_polygons(vertices, as_indices(corners.astype(np.float64), where, "the face corners"), sizes,
                             path=where)
    return from_arrays(vertices, np.r_[polygons.faces, triangles], path=where,
                       source_face=np.r_[polygons.source_face, strip + polygons.n_source_faces],
                       n_source_faces=polygons.n_source_faces + n_strips)


def _index_list(elements, name: str):
    """The (flat values, sizes) of element ``name``'s ``vertex_indices`` (or ``vertex_index``) list, or None
    when the file has no such list or it has no rows."""
    element = elements.get(name, {})
    lists = [element[k] for k in ("vertex_indices", "vertex_index") if isinstance(element.get(k), tuple)]
    return lists[0] if lists and lists[0][1].size else None


def _strip_triangles(ids: np.ndarray, sizes: np.ndarray, n_vertices: int, where: str):
    """The triangles of the triangle strips of a PLY ``tristrips`` element.

    ids (sum of sizes,) int64 the rows' lists, flat; sizes (R,) the length of each row. A strip is a run of
    vertex ids within a row, ended by -1 (the restart index) or the row's end; strips are numbered in file
    order. Triangle k of a strip v_0 v_1 ... is (v_k, v_k+1, v_k+2) for even k and (v_k+1, v_k, v_k+2) for
    odd k, so all are wound alike (VTK's order); a triangle with a repeated vertex (a join between strips
    encoded as a degenerate triangle) is dropped. Returns triangles (T, 3) int64, the strip of each (T,) int64
    and the number of strips. Raises `MeshError` for an id below -1 or at or past ``n_vertices``."""
    sep = ids == -1
    row_start = np.zeros(ids.size, dtype=bool)
    row_start[(np.cumsum(sizes) - sizes)[sizes > 0]] = True
    after_sep = np.ones(ids.size, dtype=bool)
    after_sep[1:] = sep[:-1]
    starts = ~sep & (row_start | after_sep)
    strip_of = running_count(starts) - 1  # (N,) the strip of each id (a -1 counts with the strip it ends)
    bad = ~sep & ((ids < 0) | (ids >= n_vertices))
    if bad.any():
        at = int(np.flatnonzero(bad)[0])
        raise MeshError(f"{where}: triangle strip {int(strip_of[at])} refers to a vertex out of range "
                        f"(the file has {n_vertices} vertices)")
    v, strip = ids[~sep], strip_of[~sep]
    k = np.arange(v.size) - np.flatnonzero(starts[~sep])[strip]  # (N',) position in its strip
    i = np.flatnonzero(strip[:-2] == strip[2:]) if v.size >= 3 else np.zeros(0, np.int64)
    a, b, c = v[i], v[i + 1], v[i + 2]
    odd = (k[i] % 2) == 1
    triangles = np.stack([np.where(odd, b, a), np.where(odd, a, b), c], axis=1)
    proper = (a != b) & (b != c) & (a != c)
    return triangles[proper], strip[i][proper], int(starts.sum())
