"""MeshCNN's edge labels: the `.eseg` and `.seseg` files of its segmentation datasets, read for the faces of
a mesh, and the edges MeshCNN scores.

MeshCNN (Hanocka et al., SIGGRAPH 2019) labels edges, not faces. Its segmentation datasets (COSEG's sets
`coseg_aliens`, `coseg_chairs`, `coseg_vases`, and `human_seg`) are laid out as `<set>/train/<id>.obj`,
`<set>/test/<id>.obj`, `<set>/seg/<id>.eseg` (one label id per edge) and `<set>/sseg/<id>.seseg` (per
edge, one column per label, non-zero for every label MeshCNN accepts on that edge: both sides of a part
boundary), with an optional `<set>/classes.txt` listing the ids.

Line i of both files belongs to edge i of MeshCNN's own numbering for the mesh (`meshcnn_edges`): it first
drops the triangles of zero area and those that repeat a directed side of an earlier kept triangle, then
numbers the undirected edges in the order the kept triangles reach them (triangle by triangle, sides
(0, 1), (1, 2), (2, 0)). Label ids are offset as MeshCNN offsets them: by the first id of `classes.txt`,
or without one by the smallest id in the set's `seg/` folder (its loader writes `classes.txt` from the
files' ids), so id ``offset + k`` is named "segment_<k>", as a 1-based COSEG `.seg` id k + 1 is.

Face labels from edge labels (`face_labels`): a triangle takes the label that two or three of its edges
carry; where all three differ, the smallest. A triangle MeshCNN drops has no edges of its own and stays
unlabelled.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SFCNError
from .mesh import Mesh


class EdgeLabelError(SFCNError, ValueError):
    """An `.eseg` or `.seseg` file that cannot be read or does not fit its mesh (`labels.read_labels` turns
    it into a `labels.LabelError` naming the file)."""


@dataclass(frozen=True)
class MeshcnnEdges:
    """MeshCNN's edges of a triangle mesh with F triangles.

    Attributes:
        vertices: (E, 2) int64 the vertex pair (low, high) of each edge, in MeshCNN's order.
        face_edges: (F, 3) int64 the edge of each triangle's sides (0, 1), (1, 2), (2, 0); -1 for the
            triangles MeshCNN drops.
        edge_faces: (E, 2) int64 the kept triangles on each edge, the one that reached it first in column 0;
            -1 in column 1 for an edge on one triangle.
        areas: (E,) float64 MeshCNN's edge areas: a third of the area of each kept triangle on the edge, over
            the area of all kept triangles (they sum to 1).
    """

    vertices: np.ndarray
    face_edges: np.ndarray
    edge_faces: np.ndarray
    areas: np.ndarray

    @property
    def n_edges(self) -> int:
        return int(self.vertices.shape[0])


def _triangle_areas(mesh: Mesh) -> np.ndarray:
    """(F,) float64 areas by MeshCNN's own formula, so that its zero-area test drops the same triangles."""
    v, f = mesh.vertices, mesh.faces
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 1]])
    return 0.5 * np.sqrt((cross**2).sum(axis=1))


def _kept_triangles(faces: np.ndarray, areas: np.ndarray, n_vertices: int) -> np.ndarray:
    """(F,) bool: the triangles MeshCNN keeps (nonzero area, no directed side of an earlier kept one)."""
    kept = areas != 0
    sides = faces[:, [[0, 1], [1, 2], [2, 0]]]  # (F, 3, 2) directed
    key = sides[..., 0].astype(np.int64) * max(n_vertices, 1) + sides[..., 1]  # (F, 3)
    live = key[kept].ravel()
    unique, counts = np.unique(live, return_counts=True)
    repeated = unique[counts > 1]
    if repeated.size == 0:
        return kept
    # only triangles with a repeated directed side can be dropped, and only by each other: walk those in order
    candidates = np.flatnonzero(kept & np.isin(key, repeated).any(axis=1))
    seen: set[int] = set()
    for face in candidates.tolist():
        own = key[face].tolist()
        if any(k in seen for k in own):
            kept[face] = False
        else:
            seen.update(own)
    return kept


def meshcnn_edges(mesh: Mesh) -> MeshcnnEdges:
    """MeshCNN's edge list of ``mesh``, whose faces must be the file's triangles (`EdgeLabelError` for a
    file with polygons: MeshCNN reads none)."""
    _check_triangles(mesh)
    faces = mesh.faces.astype(np.int64)
    areas = _triangle_areas(mesh)
    kept = np.flatnonzero(_kept_triangles(faces, areas, mesh.n_vertices))
    sides = np.sort(faces[kept][:, [[0, 1], [1, 2], [2, 0]]], axis=2).reshape(-1, 2)  # (3K, 2) undirected
    key = sides[:, 0] * max(mesh.n_vertices, 1) + sides[:, 1]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # edges by the side that reached them first
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    side_edge = rank[inverse.reshape(-1)]  # (3K,)
    face_edges = np.full((mesh.n_faces, 3), -1, dtype=np.int64)
    face_edges[kept] = side_edge.reshape(-1, 3)
    side_face = np.repeat(kept, 3)
    by_edge = np.argsort(side_edge, kind="stable")  # per edge, its sides in triangle order
    starts = np.searchsorted(side_edge[by_edge], np.arange(order.size))
    ends = np.r_[starts[1:], by_edge.size]
    edge_faces = np.full((order.size, 2), -1, dtype=np.int64)
    edge_faces[:, 0] = side_face[by_edge[starts]]
    two = ends - starts >= 2
    edge_faces[two, 1] = side_face[by_edge[starts[two] + 1]]
    total = areas[kept].sum()
    edge_areas = np.bincount(side_edge, weights=np.repeat(areas[kept] / 3.0, 3), minlength=order.size)
    return MeshcnnEdges(vertices=sides[first[order]], face_edges=face_edges, edge_faces=edge_faces,
                        areas=edge_areas / total if total > 0 else edge_areas)


def _check_triangles(mesh: Mesh) -> None:
    if mesh.n_source_faces != mesh.n_faces:
        raise EdgeLabelError(f"MeshCNN's edge labels need a triangle mesh, but the file has "
                             f"{mesh.n_source_faces} faces that make {mesh.n_faces} triangles")


def read_ids(text: str, n_edges: int) -> np.ndarray:
    """(E,) int64 label ids of an `.eseg` file's ``text``, as written (before the offset)."""
    values = _table(text, n_edges)
    if values.shape[1] != 1:
        raise EdgeLabelError(f"has {values.shape[1]} values on a line, expected one label id per edge")
    ids = values[:, 0]
    if np.any(ids != np.round(ids)):
        raise EdgeLabelError("holds a label id that is not an integer")
    return ids.astype(np.int64)


def read_accepted(path: Path, n_edges: int) -> np.ndarray:
    """(E, C) bool of a `.seseg` file: True where label k is accepted on the edge (MeshCNN: value > 0)."""
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise EdgeLabelError(f"cannot read the file ({exc.strerror or exc})") from None
    return _table(text, n_edges) > 0


def _table(text: str, n_edges: int) -> np.ndarray:
    rows = [line.split() for line in text.splitlines() if line.strip()]
    if len(rows) != n_edges:
        raise EdgeLabelError(f"has {len(rows)} edge lines, but MeshCNN's edge list of the mesh has {n_edges} "
                             "edges")
    widths = {len(row) for row in rows}
    if len(widths) > 1:
        raise EdgeLabelError(f"its lines hold different numbers of values ({', '.join(map(str, sorted(widths)))})")
    try:
        values = np.array(rows, dtype=np.float64).reshape(n_edges, -1)
    except ValueError:
        raise EdgeLabelError("holds a value that is not a number") from None
    if not np.all(np.isfinite(values)):
        raise EdgeLabelError("holds a value that is not finite")
    return values


def face_labels(edges: MeshcnnEdges, edge_labels: np.ndarray) -> np.ndarray:
    """(F,) int64 per triangle from (E,) edge label ids: the label of two or three of its edges, else the
    smallest of the three; -1 for a triangle MeshCNN drops."""
    labelled = edges.face_edges[:, 0] >= 0
    out = np.full(edges.face_edges.shape[0], -1, dtype=np.int64)
    a, b, c = (edge_labels[edges.face_edges[labelled, k]] for k in range(3))
    out[labelled] = np.where((a == b) | (a == c), a, np.where(b == c, b, np.minimum(np.minimum(a, b), c)))
    return out


def edge_predictions(edges: MeshcnnEdges, face_predicted: np.ndarray, face_areas: np.ndarray) -> np.ndarray:
    """(E,) int64 a face labelling (F,) as edge labels: each edge takes the label of the larger of its kept
    triangles (the first to reach it on a tie), so an edge inside a part takes the part's label."""
    first, second = edges.edge_faces[:, 0], edges.edge_faces[:, 1]
    pick = np.where((second >= 0) & (face_areas[np.maximum(second, 0)] > face_areas[first]), second, first)
    return np.asarray(face_predicted, dtype=np.int64)[pick]


def set_offset(seg_folder: Path) -> int:
    """The id offset of a MeshCNN set's `seg/` folder: the first id in `../classes.txt`, else the smallest id
    of the folder's `.eseg` files (0 when it has none). Remembered until a file is added to or removed from
    the folder or `classes.txt` changes."""
    classes = seg_folder.parent / "classes.txt"
    stamps = []
    for path in (seg_folder, classes):
        try:
            stamps.append(path.stat().st_mtime_ns)
        except OSError:
            stamps.append(None)
    return _offset(str(seg_folder.resolve()), tuple(stamps))


@functools.lru_cache(maxsize=16)
def _offset(seg_folder: str, stamps: tuple) -> int:
    classes = Path(seg_folder).parent / "classes.txt"
    if classes.is_file():
        words = classes.read_text(encoding="utf-8", errors="replace").split()
        try:
            return int(float(words[0]))
        except (IndexError, ValueError):
            raise EdgeLabelError(f"{classes}: expected the set's label ids, one per line") from None
    smallest = None
    for path in sorted(Path(seg_folder).glob("*.eseg")):
        try:
            ids = np.fromstring(path.read_text(encoding="utf-8", errors="replace"), dtype=np.float64, sep=" ")
        except ValueError:
            raise EdgeLabelError(f"{path}: holds a value that is not a number") from None
        if ids.size and (smallest is None or ids.min() < smallest):
            smallest = int(ids.min())
    return 0 if smallest is None else smallest


def soft_labels_beside(eseg_path) -> Path | None:
    """The `.seseg` of an `.eseg` in MeshCNN's layout (`<set>/sseg/<id>.seseg`), or None."""
    eseg_path = Path(eseg_path)
    candidate = eseg_path.parent.parent / "sseg" / f"{eseg_path.stem}.seseg"
    return candidate if candidate.is_file() else None
