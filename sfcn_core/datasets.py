"""Folders of labelled meshes: discovery, and deterministic seeded splits and folds stratified by category.

Layouts found by `discover` (anywhere below the root, mixed freely; `add_to_dataset` writes the PSB one):
- PSB: `<Category>/<id>.off` + `<id>_labels.txt` beside it; category = the folder's name.
- COSEG: `<Category>/shapes/<id>.off` + `<Category>/gt/<id>.seg`; category = the folder holding `shapes/`.
- A mesh with `<id>.seg` beside it; category = the folder's name.
- Labelled PLYs: `<folder>/<id>.ply` with a per-face `label` property; category = the folder's name.
- MeshCNN's segmentation sets: `<set>/{train,test}/<id>.obj` + `<set>/seg/<id>.eseg` (edge labels,
  `edge_labels`); category = the set's folder name, MeshCNN's names of COSEG's sets read as the sets' own
  (`MESHCNN_SET_NAMES`: "coseg_vases" is "Vases", as the bundled COSEG model names it); `Shape.split` =
  "train" or "test", the folder holding the mesh.

The ids of the `.seg` files of one folder share one base (`labels.seg_folder_base`), kept in `Shape.seg_base`.
"""
from __future__ import annotations

import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SFCNError
from .labels import MESHCNN_SPLITS, find_labels_beside, read_label_names, seg_folder_base
from .read_mesh import mesh_files

MESHCNN_SET_NAMES = {"coseg_aliens": "Aliens", "coseg_chairs": "Chairs", "coseg_vases": "Vases"}


class DatasetError(SFCNError, ValueError):
    """A folder that holds no usable labelled meshes, or bad split settings; the message names the folder."""


@dataclass(frozen=True)
class Shape:
    """One labelled mesh of a dataset.

    Attributes:
        mesh_path: the mesh file.
        label_path: its label file (may be mesh_path itself for a labelled PLY).
        category: e.g. "Human"; splits and folds are stratified by it.
        shape_id: the file's stem, e.g. "9".
        seg_base: for a `.seg` label file, the base (0 or 1) of the ids of its folder's `.seg` files
            (`labels.seg_folder_base`); None for other formats (or to decide as `labels.read_labels` does).
        split: "train" or "test" for a shape of a MeshCNN set (the split it ships in); None for the other
            layouts, which have none.
    """

    mesh_path: Path
    label_path: Path
    category: str
    shape_id: str
    seg_base: int | None = None
    split: str | None = None

    @property
    def label_names(self) -> list[str]:
        """Label names as the label file gives them (read from the file; "segment_<k>" for .seg)."""
        return read_label_names(self.label_path, seg_base=self.seg_base)


def _natural_key(text: str):
    return [(0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", text) if part]


def _category_of(mesh_path: Path, label_path: Path) -> str:
    if mesh_path.parent.name == "shapes" and label_path.parent.name == "gt":
        return mesh_path.parent.parent.name
    if label_path.suffix.lower() == ".eseg":
        name = mesh_path.parent.parent.name
        return MESHCNN_SET_NAMES.get(name, name)
    return mesh_path.parent.name


def _split_of(mesh_path: Path, label_path: Path) -> str | None:
    is_meshcnn = label_path.suffix.lower() == ".eseg" and mesh_path.parent.name in MESHCNN_SPLITS
    return mesh_path.parent.name if is_meshcnn else None


def discover(root) -> list[Shape]:
    """Every labelled mesh of `read_mesh.mesh_files(root)` (PSB, COSEG and labelled-PLY layouts; hidden
    files and folders left out), sorted by category then shape id (numbers in natural order). Raises
    `DatasetError` for a missing folder or one with none."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such folder")
    shapes = []
    for mesh_path in mesh_files(root):
        label_path = find_labels_beside(mesh_path)
        if label_path is None:
            continue
        category = _category_of(mesh_path, label_path)
        base = seg_folder_base(label_path.parent) if label_path.suffix.lower() == ".seg" else None
        shapes.append(Shape(mesh_path, label_path, category, mesh_path.stem, base, _split_of(mesh_path, label_path)))
    if not shapes:
        raise DatasetError(
            f"{root}: no labelled meshes found (expected <Category>/<id>.off + <id>_labels.txt, "
            "<Category>/shapes/<id>.off + <Category>/gt/<id>.seg, MeshCNN's <set>/train/<id>.obj + "
            "<set>/seg/<id>.eseg, or PLYs with a per-face 'label' property)"
        )
    shapes.sort(key=lambda s: (s.category, _natural_key(s.shape_id), str(s.mesh_path)))
    return shapes


def in_split(shapes, split: str, root) -> list[Shape]:
    """The shapes of MeshCNN's ``split`` ("train" or "test"), or every shape for "all". Raises
    `DatasetError` for another name, or when ``root``'s shapes have no split at all (only MeshCNN's layout
    has one)."""
    if split == "all":
        return list(shapes)
    if split not in MESHCNN_SPLITS:
        raise DatasetError(f"split must be one of {', '.join(MESHCNN_SPLITS)} or all, got {split!r}")
    if not any(s.split is not None for s in shapes):
        raise DatasetError(f"{root}: its shapes have no train/test split (MeshCNN's layout <set>/train, "
                           "<set>/test has one)")
    return [s for s in shapes if s.split == split]


def default_split(shapes, training: bool = False) -> str:
    """The split used when none is named: of a MeshCNN set "train" for training (and its folds) and "test"
    for evaluation, as MeshCNN's train.py and test.py use them; "all" for the other layouts."""
    if not any(s.split is not None for s in shapes):
        return "all"
    return "train" if training else "test"


def listed_name(name: str) -> str:
    """A shape name as model metadata lists it (`relative_name`), with a "\\" written on Windows before the
    names were POSIX read as "/"."""
    return name.replace("\\", "/")


def relative_name(path, root) -> str:
    """``path`` relative to the dataset folder ``root`` with "/" between its parts, as model metadata names
    its training shapes (``training.train_shapes``: "Airplane/61.off" on every system, so a model trained
    on one system is read on another); ``path`` as given where it is not below ``root``."""
    try:
        return Path(path).resolve().relative_to(Path(root).resolve()).as_posix()
    except ValueError:
        return str(path)


def _by_category(shapes, seed: int) -> dict[str, list[Shape]]:
    """Shapes grouped by category, each group shuffled by its own generator (seed and category name) so a
    category's order does not depend on which other categories are present."""
    groups: dict[str, list[Shape]] = {}
    for shape in shapes:
        groups.setdefault(shape.category, []).append(shape)
    for category, group in groups.items():
        group.sort(key=lambda s: (_natural_key(s.shape_id), str(s.mesh_path)))
        rng = np.random.default_rng([int(seed), zlib.crc32(category.encode())])
        groups[category] = [group[i] for i in rng.permutation(len(group))]
    return dict(sorted(groups.items()))


def split(shapes, fractions=(0.8, 0.2), seed: int = 0) -> list[list[Shape]]:
    """Split into len(fractions) parts, stratified by category, deterministic for a seed.

    Each category is divided by the fractions (largest remainders get the leftover shapes, earlier parts
    first on ties). Fractions must be positive and sum to 1."""
    fractions = np.asarray(fractions, dtype=np.float64)
    if fractions.ndim != 1 or fractions.size == 0 or np.any(fractions <= 0) or abs(fractions.sum() - 1) > 1e-6:
        raise DatasetError(f"fractions must be positive and sum to 1, got {fractions.tolist()}")
    parts: list[list[Shape]] = [[] for _ in fractions]
    for group in _by_category(shapes, seed).values():
        exact = fractions * len(group)
        counts = np.floor(exact).astype(int)
        leftover = len(group) - counts.sum()
        order = np.lexsort((np.arange(fractions.size), -(exact - counts)))
        counts[order[:leftover]] += 1
        start = 0
        for part, count in zip(parts, counts):
            part.extend(group[start : start + count])
            start += count
    return parts


def kfold(shapes, k: int = 5, seed: int = 0) -> list[tuple[list[Shape], list[Shape]]]:
    """k (train, test) pairs; every shape is in exactly one test part; each category is spread evenly
    over the folds. Deterministic for a seed."""
    shapes = list(shapes)
    if k < 2 or k > len(shapes):
        raise DatasetError(f"k must be between 2 and the number of shapes ({len(shapes)}), got {k}")
    folds: list[list[Shape]] = [[] for _ in range(k)]
    offset = 0
    for group in _by_category(shapes, seed).values():
        for i, shape in enumerate(group):
            folds[(offset + i) % k].append(shape)
        offset += len(group)  # the next category starts where this one stopped, so folds stay balanced
    return [([s for j, fold in enumerate(folds) if j != i for s in fold], folds[i]) for i in range(k)]


def _check_name(what: str, text: str, root: Path) -> str:
    """A category or shape id as one folder or file name: not empty, no path separator, not hidden."""
    text = str(text).strip()
    if not text or "/" in text or "\\" in text or text.startswith(".") or text != Path(text).name:
        raise DatasetError(f"{root}: the {what} {text!r} cannot be a file or folder name "
                           "(empty, a path separator or a leading dot)")
    return text


def shape_paths(root, category: str, shape_id: str) -> tuple[Path, Path]:
    """(mesh, label file) that `add_to_dataset` writes for ``shape_id`` of ``category`` below ``root``:
    `<root>/<category>/<shape_id>.off` and `<shape_id>_labels.txt`, the PSB layout `discover` reads."""
    root = Path(root)
    folder = root / _check_name("category", category, root)
    shape_id = _check_name("shape id", shape_id, root)
    return folder / f"{shape_id}.off", folder / f"{shape_id}_labels.txt"


def free_shape_id(root, category: str, stem: str) -> str:
    """``stem``, or ``stem_2``, ``stem_3``, ... : the first id whose files do not exist yet below ``root``."""
    candidate, k = stem, 1
    while any(p.exists() for p in shape_paths(root, category, candidate)):
        k += 1
        candidate = f"{stem}_{k}"
    return candidate


def add_to_dataset(root, mesh, labels, names, category: str, shape_id: str | None = None,
                   overwrite: bool = False) -> tuple[Path, Path]:
    """Write ``mesh`` (its triangles, as an ASCII OFF) and labels (F,) per triangle named ``names`` (a PSB
    `_labels.txt`, names without the category) into the dataset folder ``root`` in the PSB layout, so
    `discover(root)` finds the shape under ``category``; ``shape_id`` None = the mesh file's stem. Each file
    is written atomically (the label file first; when the mesh cannot be written a label file this call
    made is removed again). Returns (mesh path, label path). Raises `DatasetError` naming the file when one
    of the two exists and ``overwrite`` is False, or for a category or id that is no file name;
    `labels.LabelError` when the labels cannot be a PSB file (an unlabelled face)."""
    from .atomic import atomic_write
    from .labels import write_psb_labels

    root = Path(root)
    if shape_id is None:
        shape_id = Path(mesh.path).stem if mesh.path else "shape"
    mesh_path, label_path = shape_paths(root, category, shape_id)
    if not overwrite:
        for path in (mesh_path, label_path):
            if path.exists():
                raise DatasetError(f"{path}: already exists (choose another shape id, or replace it)")
    labels = np.asarray(labels)
    if labels.shape != (mesh.n_faces,):
        raise DatasetError(f"{label_path}: expected {mesh.n_faces} labels (one per triangle), got {labels.shape}")
    # the triangles are written, so the label file counts triangles: build the mesh the files describe
    from .mesh import from_arrays

    triangles = from_arrays(mesh.vertices, mesh.faces, path=str(mesh_path))
    label_existed = label_path.exists()
    write_psb_labels(label_path, triangles, labels, names, category)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    text = [f"OFF\n{len(v)} {len(f)} 0\n",
            ("%r %r %r\n" * len(v)) % tuple(v.reshape(-1).tolist()),  # %r: the shortest text that reads back equal
            ("3 %d %d %d\n" * len(f)) % tuple(f.reshape(-1).tolist())]
    try:
        with atomic_write(mesh_path, "wb") as out:
            out.write("".join(text).encode("ascii"))
    except BaseException:
        if not label_existed:
            label_path.unlink(missing_ok=True)
        raise
    return mesh_path, label_path
