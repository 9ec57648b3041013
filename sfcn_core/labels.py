"""Per-face labels: read PSB `_labels.txt`, `.seg`, labelled PLY and MeshCNN's `.eseg`; write labelled PLY,
VTK `.vtp`, OBJ, `.seg` and PSB `_labels.txt`.

Label files describe the faces of the user's file (`Mesh.n_source_faces` of them); `Labels.labels` holds one
label per triangle of `Mesh.faces` (polygons spread their label over their triangles). Writers go back to
one value per file face, in the file's order, so a labelled PLY of a quad mesh has the same quads.

Formats
- PSB `<id>_labels.txt`: lines alternate between a label name and a line of 1-based face indices; every face
  appears exactly once. Label ids follow the order in which names first appear.
- `.seg` (PSB human segmentations, COSEG ground truth): one integer per line, one line per face; a negative
  id means unlabelled. Ids are 0-based or 1-based (COSEG), and one file cannot always tell which: a COSEG
  vase without part 1 starts at 2. So the base is decided for a folder of `.seg` files when there is one
  (`seg_folder_base`: 0-based if any file of the folder has a 0, else 1-based), which a `gt/` folder (the
  COSEG layout) always is and `datasets.discover` passes for every folder of them; a lone `.seg` is 0-based
  when a 0 appears in it, else 1-based when its smallest id is 1, else 0-based. Names are "segment_<k>"
  for 0-based id k (a 1-based id k is "segment_<k-1>"); `Labels.seg_rule` says which rule was used.
- MeshCNN's `.eseg` (one label per edge, in its datasets' `<set>/seg/` folder): read for the faces by
  `edge_labels`, whose doc gives the edge order, the id offset and the rule from edges to faces.
- PLY: a per-face `label` property; names from `comment label <id> <name>` header lines (the layout
  `write_labelled_ply` writes), else "label_<k>". Files written before the category had its own
  `comment category <C>` line name labels "<C>/<name>"; they read as the newer files do, "<name>".
"""
from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import SFCNError
from .mesh import Mesh, MeshError
from .read_ply import read_ply_elements, read_ply_header

LABEL_SUFFIXES = ("_labels.txt", ".seg", ".eseg", ".ply")
WRITE_SUFFIXES = (".ply", ".vtp", ".obj", ".seg")  # `write_labels` picks the format from these
MESHCNN_SPLITS = ("train", "test")  # the folders of a MeshCNN set that hold its meshes
_WRITTEN_BY = "written by sfcn (SFCN Viewer)"  # the first header comment of every file sfcn writes
MADE_BY = "made_by"  # the header comments (PLY, OBJ) or field array (.vtp) saying how the labels were made


class LabelError(SFCNError, ValueError):
    """The one error for label files that cannot be read or do not match their mesh; the message names the
    file and what does not match."""


@dataclass(frozen=True, eq=False)
class Labels:
    """Labels of a mesh.

    Attributes:
        labels: (F,) int64 label id per triangle of the mesh, -1 = unlabelled.
        names: label names, index = label id.
        path: the file they were read from, or None.
        seg_rule: for a `.seg`, how the base of its ids was decided, in words (e.g. "1-based: no .seg file
            in <folder> has a 0"), and the same for an `.eseg`'s offset; None for other formats.
        made_by: a labelled PLY's `made_by` lines (what made its labels, as `write_labels` writes them).
    """

    labels: np.ndarray
    names: list[str]
    path: str | None = None
    seg_rule: str | None = None
    made_by: tuple[str, ...] = ()

    @property
    def n_labels(self) -> int:
        return len(self.names)


def adjacent_label_names(mesh: Mesh, labels: Labels) -> set[tuple[str, str]]:
    """The pairs of label names (each pair sorted) whose triangles share an edge somewhere on ``mesh``;
    unlabelled triangles meet nothing."""
    pairs = np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)
    a, b = labels.labels[pairs[:, 0]], labels.labels[pairs[:, 1]]
    keep = (a != b) & (a >= 0) & (b >= 0)
    met = np.unique(np.sort(np.stack([a[keep], b[keep]], axis=1), axis=1), axis=0)
    return {tuple(sorted((labels.names[i], labels.names[j]))) for i, j in met.tolist()}


def border_band(mesh: Mesh, labels: Labels, width: float, pair_widths: dict | None = None) -> np.ndarray:
    """(F,) bool: the triangles within ``width`` (in units of sqrt(total area)) of a boundary between two
    labels, walked over the face adjacency graph from centroid to centroid; a triangle on a boundary is in
    at width 0. ``pair_widths`` {(name, name): width} widens the band around the boundaries of those label
    pairs alone (names as in ``labels.names``, either order). Unlabelled triangles meet no boundary.

    For training on labels from another source whose part boundaries are drawn a little differently
    (scripts/mask_label_borders.py): the band is what to leave unlabelled, so that only the parts' interiors
    teach."""
    import scipy.sparse
    import scipy.sparse.csgraph

    if width < 0 or any(w < 0 for w in (pair_widths or {}).values()):
        raise LabelError("border band widths must be >= 0")
    per_face = np.asarray(labels.labels, dtype=np.int64)
    pairs = np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)
    a, b = pairs[:, 0], pairs[:, 1]
    la, lb = per_face[a], per_face[b]
    border = (la != lb) & (la >= 0) & (lb >= 0)  # (A,) adjacency pairs across a boundary
    steps = np.linalg.norm(mesh.face_centroids[a] - mesh.face_centroids[b], axis=1) + 1e-12
    graph = scipy.sparse.coo_matrix((np.r_[steps, steps], (np.r_[a, b], np.r_[b, a])),
                                    shape=(mesh.n_faces,) * 2).tocsr()
    unit = np.sqrt(max(float(mesh.total_area), 1e-300))
    band = np.zeros(mesh.n_faces, dtype=bool)
    names = list(labels.names)
    groups = [(border, float(width))]
    for (x, y), w in (pair_widths or {}).items():
        if x not in names or y not in names:
            continue  # a shape without one of the two labels has no such boundary
        i, j = names.index(x), names.index(y)
        groups.append((border & (((la == i) & (lb == j)) | ((la == j) & (lb == i))), float(w)))
    for crossing, w in groups:
        start = np.unique(np.r_[a[crossing], b[crossing]])
        if start.size:
            distance = scipy.sparse.csgraph.dijkstra(graph, indices=start, min_only=True, limit=w * unit * 1.0001)
            band |= distance <= w * unit
    return band


def strip_category(name: str, category: str | None = None) -> str:
    """"Human/head" -> "head": a joint model's label names carry their category (only the given category's
    prefix when ``category`` is given)."""
    if category is not None:
        prefix = f"{category}/"
        return name[len(prefix):] if name.startswith(prefix) else name
    return name.split("/", 1)[1] if "/" in name else name


# -- palette ----------------------------------------------------------------------------------------
# 20 colours chosen to be told apart on a grey-lit surface; label k gets colour k % 20.
_PALETTE = np.array(
    [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
        (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (255, 187, 120),
        (152, 223, 138), (255, 152, 150), (197, 176, 213), (196, 156, 148), (247, 182, 210),
        (219, 219, 141), (158, 218, 229), (57, 59, 121), (99, 121, 57), (140, 109, 49),
    ],
    dtype=np.uint8,
)
UNLABELLED_COLOUR = np.array((160, 160, 160), dtype=np.uint8)


def palette(n: int) -> np.ndarray:
    """(n, 3) uint8 colours of labels 0..n-1: a fixed categorical palette of 20 colours, cycling."""
    if n < 0:
        raise ValueError(f"palette size must be >= 0, got {n}")
    return _PALETTE[np.arange(n) % len(_PALETTE)].copy()


def label_colours(labels: np.ndarray, colours: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) uint8 colour of each label id (N,): ``colours`` (L, 3) uint8 per id where given (the viewer's,
    which match a ground truth's), else the palette's; unlabelled (-1) is grey."""
    labels = np.asarray(labels, dtype=np.int64)
    table = _PALETTE if colours is None else np.asarray(colours, dtype=np.uint8)
    colours = table[np.maximum(labels, 0) % len(table)]
    colours[labels < 0] = UNLABELLED_COLOUR
    return colours


# -- reading ---------------------------------------------------------------------------------------
def seg_folder_base(folder) -> int:
    """The base of the ids of every `.seg` file in ``folder``: 0 if any of them has a 0, else 1 (COSEG).
    Remembered per folder until a file in it changes (the folder's modification time)."""
    folder = Path(folder)
    try:
        stamp = folder.stat().st_mtime_ns
    except OSError as exc:
        raise LabelError(f"{folder}: cannot read the folder ({exc.strerror or exc})") from None
    return _folder_base(str(folder.resolve()), stamp)


@functools.lru_cache(maxsize=64)
def _folder_base(folder: str, stamp: int) -> int:
    for path in sorted(Path(folder).glob("*.seg")):
        try:
            text = path.read_bytes().decode("utf-8", errors="replace")
        except OSError as exc:
            raise LabelError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
        if np.any(_numbers(text, str(path), "the segment ids") == 0):
            return 0
    return 1


def _seg_base(path: Path, seg_base: int | None) -> tuple[int | None, str]:
    """(base or None for the per-file rule, the rule in words) for the .seg file ``path``."""
    if seg_base is not None:
        if seg_base not in (0, 1):
            raise ValueError(f"seg_base must be 0, 1 or None, got {seg_base!r}")
        return seg_base, f"{seg_base}-based: given for its dataset folder"
    if path.parent.name.lower() == "gt":
        base = seg_folder_base(path.parent)
        why = "a .seg file" if base == 0 else "no .seg file"
        return base, f"{base}-based: {why} in {path.parent} has a 0"
    return None, "per file: 0-based if it has a 0, else 1-based if its smallest id is 1"


def read_labels(path, mesh: Mesh, seg_base: int | None = None) -> Labels:
    """Read `_labels.txt`, `.seg`, a labelled `.ply` or MeshCNN's `.eseg` for ``mesh``.

    ``seg_base`` (0 or 1) is the base of a `.seg` file's ids, as `datasets.Shape.seg_base` decides it for
    a folder; None decides it for a file in a `gt/` folder by `seg_folder_base`, and for any other `.seg`
    from the file alone (the module doc); an `.eseg`'s `seg_rule` says how its ids were offset. Returns
    `Labels` with labels (F,) per triangle of ``mesh``. Raises `LabelError` naming the file when it cannot
    be read or its face (edge) count differs from the mesh's (found vs expected)."""
    path = Path(path)
    where = str(path)
    rule = None
    if not path.is_file():
        raise LabelError(f"{where}: no such label file")
    name = path.name.lower()
    made_by: tuple[str, ...] = ()
    if name.endswith(".ply"):
        per_face, names, made_by = _read_ply_labels(path, where, mesh.n_source_faces)
    else:
        try:
            text = path.read_bytes().decode("utf-8", errors="replace")
        except OSError as exc:
            raise LabelError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
        if name.endswith(".seg"):
            base, rule = _seg_base(path, seg_base)
            per_face, names = _parse_seg(text, where, mesh.n_source_faces, base)
        elif name.endswith(".eseg"):
            per_face, names, rule = _read_eseg(path, where, mesh, text)
        elif name.endswith(".txt"):
            per_face, names = _parse_psb(text, where, mesh.n_source_faces)
        else:
            raise LabelError(f"{where}: unsupported label file (supported: {', '.join(LABEL_SUFFIXES)})")
    return Labels(labels=mesh.from_source_faces(per_face), names=names, path=where, seg_rule=rule, made_by=made_by)


def read_label_names(label_path, seg_base: int | None = None) -> list[str]:
    """Label names of a label file without reading its mesh: names in order of first appearance (PSB),
    "segment_<k>" for the ids of a .seg (its base as `read_labels` decides it with ``seg_base``),
    `comment label` names (or "label_<k>") of a PLY."""
    path = Path(label_path)
    where = str(path)
    if path.suffix.lower() == ".ply":
        faces = read_ply_elements(path)[0].get("face", {}).get("label")
        n = 0 if faces is None or isinstance(faces, tuple) else len(faces)
        return _read_ply_labels(path, where, n)[1]
    text = path.read_text(encoding="utf-8", errors="replace")  # as read_labels reads it, on any system
    if path.suffix.lower() == ".seg":
        return _seg_ids(_numbers(text, where, "the segment ids"), _seg_base(path, seg_base)[0])[1]
    if path.suffix.lower() == ".eseg":
        ids = _numbers(text, where, "the edge label ids") - _eseg_offset(path, where)[0]
        return [f"segment_{k}" for k in range(int(ids.max()) + 1 if ids.size else 0)]
    names: list[str] = []
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for name in lines:
        if _is_name_line(name) and name not in names:
            names.append(name)
    return names


def _numbers(text: str, where: str, what: str) -> np.ndarray:
    try:
        values = np.fromstring(text, dtype=np.float64, sep=" ")
    except ValueError:
        raise LabelError(f"{where}: {what} contain a value that is not a number") from None
    if values.size and (not np.all(np.isfinite(values)) or np.any(values != np.round(values))):
        raise LabelError(f"{where}: {what} contain a value that is not an integer")
    if values.size and np.abs(values).max() > 2**62:
        raise LabelError(f"{where}: {what} contain an integer out of range")
    return values.astype(np.int64)


def _is_name_line(line: str) -> bool:
    """A non-empty stripped line of a PSB label file that names a label (not a line of face indices)."""
    return line[0] not in "0123456789+-"


def _parse_psb(text: str, where: str, n_faces: int) -> tuple[np.ndarray, list[str]]:
    # a line starting with a digit lists faces of the label named last; any other line is a name (a name
    # with no index line after it is a label with no faces)
    lines = [line.strip() for line in text.splitlines() if line.strip()]  # a few dozen lines: names + index lists
    if not lines:
        raise LabelError(f"{where}: the label file is empty")
    names: list[str] = []
    index_parts, label_parts = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for line in lines:
        if _is_name_line(line):
            if line not in names:
                names.append(line)
            current = names.index(line)
            continue
        if not names:
            raise LabelError(f"{where}: face indices come before any label name (expected a name line first)")
        indices = _numbers(line, where, f"the face indices of '{names[current]}'")
        index_parts.append(indices)
        label_parts.append(np.full(indices.size, current, dtype=np.int64))
    faces = np.concatenate(index_parts) - 1  # the file counts faces from 1
    labels = np.concatenate(label_parts)
    if faces.size and (faces.min() < 0 or faces.max() >= n_faces):
        found = int(faces.max()) + 1 if faces.max() >= n_faces else int(faces.min()) + 1
        raise LabelError(
            f"{where}: refers to face {found}, but the mesh has {n_faces} faces (face indices count from 1)"
        )
    per_face = np.full(n_faces, -1, dtype=np.int64)
    per_face[faces] = labels
    n_listed = int(np.unique(faces).size)
    if n_listed != faces.size:
        raise LabelError(f"{where}: {faces.size - n_listed} faces are listed more than once")
    if n_listed != n_faces:
        raise LabelError(f"{where}: labels {n_listed} faces, but the mesh has {n_faces} faces")
    return per_face, names


def _parse_seg(text: str, where: str, n_faces: int, base: int | None) -> tuple[np.ndarray, list[str]]:
    values = _numbers(text, where, "the segment ids")
    if values.size != n_faces:
        raise LabelError(f"{where}: has {values.size} face labels, but the mesh has {n_faces} faces")
    if base == 1 and np.any(values == 0):
        raise LabelError(f"{where}: has id 0, but the .seg files of its folder are 1-based (no other has a 0)")
    return _seg_ids(values, base)


def _seg_ids(values: np.ndarray, base: int | None) -> tuple[np.ndarray, list[str]]:
    """The .seg rule: (N,) ids as read -> 0-based ids (-1 = unlabelled) and their names "segment_<k>";
    ``base`` 0 or 1, or None to decide it from these ids alone."""
    labelled = values >= 0
    if base is None:
        base = int(labelled.any() and not np.any(values == 0) and values[labelled].min() == 1)
    if base == 1:
        values = np.where(labelled, values - 1, -1)  # 1-based (COSEG)
    values = np.where(labelled, values, -1)
    n = int(values.max()) + 1 if labelled.any() else 0
    return values, [f"segment_{k}" for k in range(n)]


def _eseg_offset(path: Path, where: str) -> tuple[int, str]:
    """(id offset, the rule in words) of an `.eseg` file's set (`edge_labels.set_offset`)."""
    from . import edge_labels

    try:
        offset = edge_labels.set_offset(path.parent)
    except (edge_labels.EdgeLabelError, OSError) as exc:
        raise LabelError(f"{where}: {exc}") from None
    classes = path.parent.parent / "classes.txt"
    source = (f"the first id of {classes}" if classes.is_file()
              else f"the smallest id of the .eseg files in {path.parent}")
    return offset, f"MeshCNN edge labels, ids offset by {offset}: {source}"


def _read_eseg(path: Path, where: str, mesh: Mesh, text: str) -> tuple[np.ndarray, list[str], str]:
    from . import edge_labels

    offset, rule = _eseg_offset(path, where)
    try:
        edges = edge_labels.meshcnn_edges(mesh)
        ids = edge_labels.read_ids(text, edges.n_edges) - offset
    except edge_labels.EdgeLabelError as exc:
        raise LabelError(f"{where}: {exc}") from None
    if ids.size and ids.min() < 0:
        raise LabelError(f"{where}: has id {int(ids.min()) + offset}, below its set's offset {offset} ({rule})")
    n = int(ids.max()) + 1 if ids.size else 0
    return edge_labels.face_labels(edges, ids), [f"segment_{k}" for k in range(n)], rule


def _read_ply_labels(path: Path, where: str, n_faces: int) -> tuple[np.ndarray, list[str], tuple[str, ...]]:
    """(per-face ids, names, made_by lines) of a labelled PLY."""
    try:
        elements, comments = read_ply_elements(path)
    except MeshError as exc:
        raise LabelError(str(exc)) from None
    face = elements.get("face", {})
    label = face.get("label")
    if label is None or isinstance(label, tuple):
        raise LabelError(f"{where}: the PLY file has no per-face 'label' property")
    values = np.asarray(label)
    if np.issubdtype(values.dtype, np.floating):
        if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
            raise LabelError(f"{where}: the 'label' property holds values that are not integers")
    values = values.astype(np.int64)
    if values.size != n_faces:
        raise LabelError(f"{where}: has {values.size} face labels, but the mesh has {n_faces} faces")
    values = np.where(values >= 0, values, -1)
    named: dict[int, str] = {}
    for comment in comments:
        words = comment.split(None, 2)
        if len(words) >= 2 and words[0] == "label" and words[1].lstrip("-").isdigit():
            named[int(words[1])] = words[2].strip() if len(words) == 3 else f"label_{words[1]}"
    if _WRITTEN_BY in comments and not any(c.split(None, 1)[:1] == ["category"] for c in comments):
        # written by an older sfcn: "<category>/<name>" in every label line
        category = _shared_category(list(named.values()))
        named = {k: strip_category(name, category) for k, name in named.items()} if category else named
    n = max(int(values.max()) + 1 if values.size else 0, max(named) + 1 if named else 0)
    made_by = tuple(c.split(None, 1)[1] for c in comments if c.split(None, 1)[:1] == [MADE_BY] and " " in c.strip())
    return values, [named.get(k, f"label_{k}") for k in range(n)], made_by


def find_labels_beside(mesh_path) -> Path | None:
    """The label file that goes with a mesh file, or None: `<stem>_labels.txt`, `<stem>.seg`, the COSEG
    layout's `../gt/<stem>.seg`, MeshCNN's `../seg/<stem>.eseg` (for a mesh in its `train/` or `test/`), or
    the mesh itself when it is a PLY with a per-face `label` property."""
    mesh_path = Path(mesh_path)
    stem = mesh_path.stem
    for candidate in (
        mesh_path.with_name(f"{stem}_labels.txt"),
        mesh_path.with_name(f"{stem}.seg"),
        mesh_path.parent.parent / "gt" / f"{stem}.seg",
        *([mesh_path.parent.parent / "seg" / f"{stem}.eseg"] if mesh_path.parent.name in MESHCNN_SPLITS else []),
    ):
        if candidate.is_file():
            return candidate
    if mesh_path.suffix.lower() == ".ply" and _ply_has_face_labels(mesh_path):
        return mesh_path
    return None


def _ply_has_face_labels(path: Path) -> bool:
    try:
        face = read_ply_header(path).element("face")
    except MeshError:
        return False
    return face is not None and any(name == "label" and size is None for name, size, _ in face[1])


# -- writing ---------------------------------------------------------------------------------------
def _check_labels(mesh: Mesh, labels) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.shape != (mesh.n_faces,):
        raise ValueError(f"labels must have shape ({mesh.n_faces},) (one per triangle), got {labels.shape}")
    if not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels must be integers, got dtype {labels.dtype}")
    return labels.astype(np.int64)


def _source_polygons(mesh: Mesh) -> tuple[np.ndarray, np.ndarray] | None:
    """The file's polygons rebuilt from their fans: corners (sum of sizes,) and sizes (n_source_faces,), or
    None when the triangles are not fans in source order (then triangles are written)."""
    if mesh.n_faces == mesh.n_source_faces and np.array_equal(mesh.source_face, np.arange(mesh.n_faces)):
        return mesh.faces.reshape(-1), np.full(mesh.n_faces, 3, dtype=np.int64)
    src = mesh.source_face
    if src.size == 0 or np.any(np.diff(src) < 0) or src[0] != 0 or src[-1] != mesh.n_source_faces - 1:
        return None
    n_tri = np.bincount(src, minlength=mesh.n_source_faces)
    if np.any(n_tri == 0) or n_tri.max() > 253:
        return None
    first = np.cumsum(n_tri) - n_tri
    faces = mesh.faces
    continues = np.ones(mesh.n_faces, dtype=bool)
    continues[first] = False
    later = np.flatnonzero(continues)
    if np.any(faces[later, 0] != faces[first[src[later]], 0]) or np.any(faces[later, 1] != faces[later - 1, 2]):
        return None
    keep = np.zeros((mesh.n_faces, 3), dtype=bool)
    keep[:, 2] = True
    keep[first, :2] = True  # a fan's first triangle gives three corners, each later one its third corner
    return faces[keep], n_tri + 2


def _shared_category(names: list[str]) -> str | None:
    """The "<C>/" prefix every name has (a joint model's names carry their category), else None."""
    prefixes = {n.split("/", 1)[0] if "/" in n else None for n in names}
    return prefixes.pop() if len(prefixes) == 1 else None


def _split_category(names, category: str | None, labels: np.ndarray) -> tuple[str | None, list[str]]:
    """(category, names without it) for a file: ``category`` if given, else the one "<C>/" prefix every name
    shares (a joint model's names); names are made one line each, empty ones and those of ids in
    ``labels`` past the end of ``names`` "label_<k>"."""
    names = [" ".join(str(n).split()) for n in names]
    category = " ".join(str(category).split()) if category else _shared_category(names)
    if category:
        names = [strip_category(n, category) for n in names]
    names += [""] * (int(labels.max(initial=-1)) + 1 - len(names))
    return category or None, [n or f"label_{k}" for k, n in enumerate(names)]


def _file_faces(mesh: Mesh, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a writer writes: corners (sum of sizes,), sizes (faces,) and a label per face (faces,): the
    file's faces in its order, else the triangles."""
    polygons = _source_polygons(mesh)
    if polygons is None:
        return mesh.faces.reshape(-1), np.full(mesh.n_faces, 3, np.int64), labels
    return polygons[0], polygons[1], mesh.to_source_faces(labels)


def write_labels(path, mesh: Mesh, labels, names, category: str | None = None, colours=None,
                 made_by: Sequence[str] = ()) -> None:
    """Write labels (F,) per triangle in the format the suffix of ``path`` names (`WRITE_SUFFIXES`):
    `write_labelled_ply`, `write_vtp`, `write_obj` or `write_seg` (``colours``: see `label_colours`, for
    the formats with colours), or `write_psb_labels` for a name ending in `_labels.txt`. ``made_by``: lines
    saying how the labels were made (`pipeline.Segmentation.made_by`), kept in the formats with a header
    (PLY and OBJ comments, a `.vtp` field array); `.seg` and `_labels.txt` have no place for them. Raises
    ValueError for another suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        write_labelled_ply(path, mesh, labels, names, category, colours, made_by)
    elif suffix == ".vtp":
        write_vtp(path, mesh, labels, names, category, colours, made_by)
    elif suffix == ".obj":
        write_obj(path, mesh, labels, names, category, made_by)
    elif suffix == ".seg":
        write_seg(path, mesh, labels)
    elif Path(path).name.lower().endswith("_labels.txt"):
        write_psb_labels(path, mesh, labels, names, category)
    else:
        raise ValueError(f"{path}: cannot write labels as '{suffix}' (supported: {', '.join(WRITE_SUFFIXES)}, "
                         "_labels.txt)")


def write_labelled_ply(path, mesh: Mesh, labels, names, category: str | None = None, colours=None,
                       made_by: Sequence[str] = ()) -> None:
    """Write ``mesh`` with labels (F,) per triangle as a binary little-endian PLY, atomically.

    Layout: vertices float32 x y z; faces `list uchar int vertex_indices`, `int label`, `float quality`
    (the label again, where MeshLab shows and selects per-face values) and `uchar red green blue` (the
    `palette` colour, or ``colours``' by `label_colours`; grey for -1); header comments `category <C>`
    (``category``, or the "<C>/" prefix all names share), one `label <id> <name>` per name, without the
    category, and one `made_by <line>` per line of ``made_by``. Faces are the file's faces in the file's
    order (polygons stay polygons), each with the label of its first triangle."""
    labels = _check_labels(mesh, labels)
    category, names = _split_category(names, category, labels)
    corners, sizes, per_face = _file_faces(mesh, labels)
    header = ["ply", "format binary_little_endian 1.0", f"comment {_WRITTEN_BY}"]
    header += [f"comment {MADE_BY} {line}" for line in _one_line_each(made_by)]
    header += [] if category is None else [f"comment category {category}"]
    header += [f"comment label {k} {n}" for k, n in enumerate(names)]
    header += [
        f"element vertex {mesh.n_vertices}",
        "property float x", "property float y", "property float z",
        f"element face {sizes.size}",
        "property list uchar int vertex_indices", "property int label", "property float quality",
        "property uchar red", "property uchar green", "property uchar blue",
        "end_header",
    ]
    vertex_bytes = np.ascontiguousarray(mesh.vertices, dtype="<f4").tobytes()
    face_bytes = _face_rows(corners, sizes, per_face, label_colours(per_face, colours))
    with atomic_write(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("utf-8"))
        f.write(vertex_bytes)
        f.write(face_bytes)


def _one_line_each(made_by: Sequence[str]) -> list[str]:
    """The lines of ``made_by`` as header lines: a line break inside one would end the header line early."""
    return [" ".join(str(line).split()) for line in made_by]


def _face_rows(corners: np.ndarray, sizes: np.ndarray, per_face: np.ndarray, rgb: np.ndarray) -> bytes:
    """Binary face rows (count uchar, corners int32, label int32, quality float32, rgb uchar), built with
    arrays."""
    if sizes.size and np.all(sizes == sizes[0]):
        k = int(sizes[0])
        row = np.dtype([("n", "u1"), ("v", "<i4", (k,)), ("label", "<i4"), ("quality", "<f4"), ("rgb", "u1", (3,))])
        rows = np.empty(sizes.size, dtype=row)
        rows["n"] = k
        rows["v"] = corners.reshape(-1, k)
        rows["label"] = per_face
        rows["quality"] = per_face
        rows["rgb"] = rgb
        return rows.tobytes()
    row_len = 1 + 4 * sizes + 4 + 4 + 3
    start = np.cumsum(row_len) - row_len
    buf = np.zeros(int(row_len.sum()), dtype=np.uint8)
    buf[start] = sizes
    rank = np.arange(corners.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    at = np.repeat(start + 1, sizes) + 4 * rank
    buf[at[:, None] + np.arange(4)] = corners.astype("<i4").view(np.uint8).reshape(-1, 4)
    label_at = start + 1 + 4 * sizes
    buf[label_at[:, None] + np.arange(4)] = per_face.astype("<i4").view(np.uint8).reshape(-1, 4)
    buf[(label_at + 4)[:, None] + np.arange(4)] = per_face.astype("<f4").view(np.uint8).reshape(-1, 4)
    buf[(label_at + 8)[:, None] + np.arange(3)] = rgb
    return buf.tobytes()


def write_vtp(path, mesh: Mesh, labels, names, category: str | None = None, colours=None,
              made_by: Sequence[str] = ()) -> None:
    """Write ``mesh`` with labels (F,) per triangle as VTK XML PolyData (`.vtp`, for pyvista and ParaView),
    atomically: the file's faces in its order, cell arrays `label` (int32, -1 = unlabelled) and `RGB`
    (uint8 palette colours, or ``colours``' by `label_colours`), field arrays `label_names` (without the
    category), `category` and, with ``made_by``, `made_by` (its lines)."""
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    labels = _check_labels(mesh, labels)
    category, names = _split_category(names, category, labels)
    corners, sizes, per_face = _file_faces(mesh, labels)
    cells = np.empty(sizes.size + corners.size, dtype=np.int64)  # VTK's legacy layout: n, i_1 .. i_n per face
    count_at = np.cumsum(sizes + 1) - (sizes + 1)
    cells[count_at] = sizes
    is_corner = np.ones(cells.size, dtype=bool)
    is_corner[count_at] = False
    cells[is_corner] = corners
    poly = pv.PolyData(np.asarray(mesh.vertices, dtype=np.float64), cells)  # every digit the mesh has
    poly.cell_data["label"] = per_face.astype(np.int32)
    poly.cell_data["RGB"] = label_colours(per_face, colours)
    poly.field_data["label_names"] = np.array(names, dtype=str)
    poly.field_data["category"] = np.array([category or ""], dtype=str)
    if made_by:
        poly.field_data[MADE_BY] = np.array(_one_line_each(made_by), dtype=str)
    writer = vtkXMLPolyDataWriter()
    writer.SetInputData(poly)
    writer.SetDataModeToBinary()  # base64 inline, zlib-compressed: text the output string holds whole
    writer.SetCompressionLevel(1)  # the default level takes much longer for a file barely smaller
    writer.SetWriteToOutputString(True)
    if not writer.Write():
        raise OSError(f"{path}: VTK could not write the PolyData")
    with atomic_write(path, "wb") as f:
        f.write(writer.GetOutputString().encode("ascii"))


def write_obj(path, mesh: Mesh, labels, names, category: str | None = None, made_by: Sequence[str] = ()) -> None:
    """Write ``mesh`` as a Wavefront OBJ with one group per label, atomically: `g <name>` (the name without
    the category, spaces as "_") followed by that label's faces, in label order, then `g unlabelled` for
    faces labelled -1. A group line is written for every label, faces or not, so the k-th group is label k.
    The file's faces (polygons stay polygons), in the file's order within a group; comments give the
    category, `label <id> <name>` and one `made_by <line>` per line of ``made_by``. OBJ has no per-face data:
    the faces are ordered by label."""
    labels = _check_labels(mesh, labels)
    category, names = _split_category(names, category, labels)
    corners, sizes, per_face = _file_faces(mesh, labels)
    lines = [f"# {_WRITTEN_BY}"] + [f"# {MADE_BY} {line}" for line in _one_line_each(made_by)]
    lines += [] if category is None else [f"# category {category}"]
    lines += [f"# label {k} {n}" for k, n in enumerate(names)]
    v = np.asarray(mesh.vertices, dtype=np.float64)
    # %r: the shortest text that reads back as the same float
    parts = ["\n".join(lines) + "\n", ("v %r %r %r\n" * len(v)) % tuple(v.reshape(-1).tolist())]
    group = np.where(per_face >= 0, per_face, len(names))  # unlabelled faces last
    order = np.argsort(group, kind="stable")
    sizes_o = sizes[order]
    first = np.cumsum(sizes) - sizes
    corners_o = corners[np.repeat(first[order], sizes_o) + np.arange(int(sizes_o.sum()))
                        - np.repeat(np.cumsum(sizes_o) - sizes_o, sizes_o)] + 1  # OBJ counts vertices from 1
    face_bounds = np.searchsorted(group[order], np.arange(len(names) + 2))
    corner_bounds = np.concatenate([[0], np.cumsum(sizes_o)])[face_bounds]
    templates = np.array(["f" + " %d" * k + "\n" for k in range(int(sizes.max(initial=3)) + 1)], dtype=object)
    groups = [n.replace(" ", "_") for n in names] + ["unlabelled"]
    for k, name in enumerate(groups):
        lo, hi = face_bounds[k], face_bounds[k + 1]
        if k == len(names) and lo == hi:
            break  # no unlabelled face: no group for them
        parts.append(f"g {name}\n")
        group_corners = corners_o[corner_bounds[k]:corner_bounds[k + 1]]
        parts.append("".join(templates[sizes_o[lo:hi]]) % tuple(group_corners.tolist()))
    with atomic_write(path, "wb") as f:
        f.write("".join(parts).encode("utf-8"))


def write_seg(path, mesh: Mesh, labels) -> None:
    """Write labels (F,) per triangle as a `.seg`: one 0-based id per file face and line (-1 = unlabelled),
    atomically."""
    labels = _check_labels(mesh, labels)
    per_face = mesh.to_source_faces(labels)
    text = "\n".join(map(str, per_face.tolist())) + "\n"
    with atomic_write(path, "wb") as f:
        f.write(text.encode("ascii"))


def write_psb_labels(path, mesh: Mesh, labels, names, category: str | None = None) -> None:
    """Write labels (F,) per triangle as a PSB `_labels.txt`, atomically: for each label id in order, its
    name (without the category, as PSB files have them) and, unless it has no face, one line of its 1-based
    file-face indices. Every name is written, so `read_labels` gives back the same ids and names. Raises
    `LabelError` naming the file when a face is unlabelled (a PSB file lists every face) or a name would
    read back as a line of indices (it starts with a digit, "+" or "-") or twice (two labels of one name)."""
    labels = _check_labels(mesh, labels)
    _, names = _split_category(names, category, labels)
    per_face = mesh.to_source_faces(labels)
    unlabelled = int(np.count_nonzero(per_face < 0))
    if unlabelled:
        raise LabelError(f"{path}: {unlabelled} faces are unlabelled, and a PSB label file lists every face")
    for name in names:
        if not _is_name_line(name):
            raise LabelError(f"{path}: the label name {name!r} starts with a digit, '+' or '-' and would read "
                             "back as face indices")
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise LabelError(f"{path}: the label name {twice[0]!r} is used by more than one label")
    order = np.argsort(per_face, kind="stable")  # file faces grouped by label, in file order within one
    bounds = np.searchsorted(per_face[order], np.arange(len(names) + 1))
    faces_text = (order + 1).astype(str)
    lines = []
    for k, name in enumerate(names):
        lines.append(name)
        if bounds[k + 1] > bounds[k]:
            lines.append(" ".join(faces_text[bounds[k]:bounds[k + 1]].tolist()))
    with atomic_write(path, "wb") as f:
        f.write(("\n".join(lines) + "\n").encode("utf-8"))
