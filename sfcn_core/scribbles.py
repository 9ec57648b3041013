"""Scribble files: the strokes of `sfcn segment --scribbles S.txt`, one painted face a line.

Format (text, UTF-8)::

    # comments and blank lines are allowed
    <face> <label>

``face`` is the 0-based index of the file's face (`Mesh.n_source_faces` order, the order of the PLY and
.seg files sfcn writes; a polygon is one face, however many triangles it has), ``label`` one of the
category's label names, with or without its ``Category/`` prefix. Several lines for one face: the last
wins. `read_scribbles` checks the lines against the mesh (two fields, an integer face in range) at once,
and `Scribbles.label_ids` the names against the segmentation's labels, each bad line one `ScribbleError`
naming the file and the line number. `write_scribbles` writes the same format atomically, so files round
trip. `Scribbles.triangles(mesh, ids)` spreads the file faces over their triangles for
`corrections.Corrector.refine`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import SFCNError
from .labels import strip_category

__all__ = ["ScribbleError", "Scribbles", "read_scribbles", "write_scribbles"]


class ScribbleError(SFCNError, ValueError):
    """A scribble file that cannot be read or does not fit its mesh or labels; the message names the file
    and the line."""


@dataclass(frozen=True, eq=False)
class Scribbles:
    """The strokes of a scribble file, one entry per painted file face (the last line for a face kept), in
    file order.

    faces: (S,) int64 file faces; names: [S] label names as written; lines: (S,) int64 their 1-based line
    numbers; path: the file."""

    faces: np.ndarray
    names: list[str]
    lines: np.ndarray
    path: str

    def label_ids(self, label_names) -> np.ndarray:
        """(S,) int64 the index in ``label_names`` of each entry's name, matched with or without the
        ``Category/`` prefix on either side; an unknown name is a `ScribbleError` naming the line."""
        index: dict[str, int] = {}
        for k, name in enumerate(label_names):
            index.setdefault(str(name), k)
        for k, name in enumerate(label_names):
            index.setdefault(strip_category(str(name)), k)
        ids = np.empty(len(self.names), dtype=np.int64)
        for i, name in enumerate(self.names):
            k = index.get(name, index.get(strip_category(name)))
            if k is None:
                known = ", ".join(dict.fromkeys(strip_category(str(n)) for n in label_names))
                raise ScribbleError(f"{self.path}: line {self.lines[i]}: unknown label {name!r} (labels: {known})")
            ids[i] = k
        return ids

    def triangles(self, mesh, label_ids) -> tuple[np.ndarray, np.ndarray]:
        """(triangles (T,) int64, labels (T,) int64): every triangle of each painted file face of ``mesh``
        with that face's label in ``label_ids`` (S,)."""
        label_ids = np.asarray(label_ids, dtype=np.int64)
        per_face = np.full(mesh.n_source_faces, -1, dtype=np.int64)
        per_face[self.faces] = label_ids  # faces are unique
        labels = per_face[mesh.source_face]
        triangles = np.flatnonzero(labels >= 0)
        return triangles, labels[triangles]


def read_scribbles(path, n_source_faces: int) -> Scribbles:
    """The strokes of the scribble file ``path`` for a mesh of ``n_source_faces`` file faces; a line that
    is not two fields, or whose face is not an integer in 0..n_source_faces-1, is a `ScribbleError`
    naming the file and the line. Label names are checked by `Scribbles.label_ids`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScribbleError(f"{path}: no such scribble file") from None
    except UnicodeDecodeError:
        raise ScribbleError(f"{path}: not a text file (UTF-8)") from None
    except OSError as exc:
        raise ScribbleError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    last: dict[int, tuple[str, int]] = {}  # face -> (name, line); a later line for a face replaces it
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) != 2:
            raise ScribbleError(f"{path}: line {number}: expected '<face> <label>', got {len(fields)} fields")
        try:
            face = int(fields[0])
        except ValueError:
            raise ScribbleError(f"{path}: line {number}: the face {fields[0]!r} is not an integer") from None
        if not 0 <= face < n_source_faces:
            raise ScribbleError(f"{path}: line {number}: face {face} is out of range (the mesh has "
                                f"{n_source_faces} faces, 0..{n_source_faces - 1})")
        last.pop(face, None)  # keep file order of the lines that win
        last[face] = (fields[1], number)
    faces = np.fromiter(last.keys(), dtype=np.int64, count=len(last))
    return Scribbles(faces=faces, names=[name for name, _ in last.values()],
                     lines=np.array([n for _, n in last.values()], dtype=np.int64), path=str(path))


def write_scribbles(path, faces, labels, label_names, comment: str | None = None) -> None:
    """Write strokes atomically: file faces (S,) with label ids (S,) into ``label_names``, one
    ``<face> <name>`` line each, names without their category prefix; ``comment`` as a first ``#`` line."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    if faces.shape != labels.shape:
        raise ScribbleError(f"{path}: faces and labels differ in length ({faces.size} and {labels.size})")
    if labels.size and (labels.min() < 0 or labels.max() >= len(label_names)):
        raise ScribbleError(f"{path}: label ids must be in 0..{len(label_names) - 1}")
    if faces.size and faces.min() < 0:
        raise ScribbleError(f"{path}: faces must be >= 0")
    names = [strip_category(str(n)) for n in label_names]
    if any(not n or any(c.isspace() or c == "#" for c in n) for n in names):
        raise ScribbleError(f"{path}: a label name is empty or holds a space or '#': cannot be written")
    lines = [f"# {' '.join(comment.splitlines())}"] if comment else []
    lines += [f"{f} {names[k]}" for f, k in zip(faces.tolist(), labels.tolist())]
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines) + "\n")
