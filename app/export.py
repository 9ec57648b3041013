"""Writing what the viewer shows: the shown labels in any format `sfcn_core.labels.write_labels` writes
(`export_labels`, a plain function of the document), and images as PNG; every file is written atomically,
into a folder that exists, and a file that cannot be written is reported by its own name."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui

from sfcn_core.errors import SFCNError
from sfcn_core.labels import WRITE_SUFFIXES

LABEL_KINDS = tuple(suffix[1:] for suffix in WRITE_SUFFIXES)  # "ply", "vtp", "obj", "seg"
# the file dialog's filter per kind: what each file is for, so a user picks the one their tool reads
FILTERS = {
    "ply": "Labelled PLY: label, MeshLab quality, colours (*.ply)",
    "vtp": "VTK PolyData for pyvista and ParaView: label cell array (*.vtp)",
    "obj": "OBJ, one group per label (*.obj)",
    "seg": "Segmentation, one label per face (*.seg)",
    "png": "PNG image (*.png)",
}


class ExportError(SFCNError):
    """There is nothing to export, the kind is not one of LABEL_KINDS, or the file cannot be written there."""


def kind_for(path, chosen: str) -> str:
    """The kind a typed file name asks for: its suffix where that names a label format (a user who types
    "x.obj" means OBJ whatever filter is chosen), else ``chosen``, the dialog's filter."""
    suffix = Path(path).suffix.lower()[1:]
    return suffix if chosen in LABEL_KINDS and suffix in LABEL_KINDS else chosen


def output_path(path, kind: str) -> Path:
    """``path`` with the suffix of ``kind`` added when it does not end in it ("shape" -> "shape.ply",
    "shape.v2" -> "shape.v2.ply"); raises `ExportError` naming the file when its folder does not exist (it is
    not created: a mistyped folder would hide the file) or cannot be written in."""
    from sfcn_core.atomic import output_problem

    path = Path(path)
    if path.suffix.lower() != f".{kind}":
        path = path.with_name(f"{path.name}.{kind}")
    if not path.parent.exists():
        raise ExportError(f"{path}: the folder {path.parent} does not exist")
    problem = output_problem(path)
    if problem is not None:
        raise ExportError(f"{path}: {problem}")
    return path


def _write(path: Path, write) -> None:
    """Run ``write()``; an OSError becomes an `ExportError` that names ``path``, not the hidden temporary
    file beside it that `atomic_write` was writing (permissions can say yes and the folder still refuse:
    root, read-only mounts)."""
    try:
        write()
    except OSError as exc:
        if exc.strerror is None:  # ours, already naming the file (a PNG Qt cannot encode)
            raise ExportError(str(exc)) from None
        raise ExportError(f"{path}: cannot be written in {path.parent} ({exc.strerror})") from None


def export_labels(document, kind: str, path) -> Path:
    """Write ``document``'s shown labels (`Document.shown_labels`: the shown label quantity, kept ones too,
    else refined, else predicted, else ground truth) as ``kind`` (one of LABEL_KINDS, through
    `sfcn_core.labels.write_labels`) to ``path`` with its suffix added where missing (`output_path`);
    returns the path written. Raises `ExportError` when there are no labels or the file cannot be
    written."""
    from sfcn_core.labels import write_labels

    if kind not in LABEL_KINDS:
        raise ExportError(f"{path}: unknown export kind {kind!r} (one of {', '.join(LABEL_KINDS)})")
    shown = document.shown_label_quantity()
    if shown is None:
        raise ExportError("nothing to export: segment the mesh or load ground truth first")
    labels, names = shown.values, list(shown.label_names)
    path = output_path(path, kind)
    # the colours shown (a segmentation's match the ground truth's), so the file looks as the view did
    category = shown.category or document.category  # kept labels keep the category they were made for
    made_by = document.made_by(shown)  # which model, category and cut made them: the file says so
    _write(path, lambda: write_labels(path, document.mesh, labels, names, category, shown.colours, made_by))
    return path


def export_png(path, image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 image as PNG to ``path`` (".png" added where missing, checked as
    `export_labels` checks its file); returns the path written."""
    path = output_path(path, "png")
    _write(path, lambda: atomic_png(path, image))
    return path


def atomic_png(path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG, atomically."""
    image = np.ascontiguousarray(image[..., :3], dtype=np.uint8)
    h, w = image.shape[:2]
    save_qimage_png(path, QtGui.QImage(image.data, w, h, 3 * w, QtGui.QImage.Format_RGB888))


def save_qimage_png(path, qimage: QtGui.QImage) -> None:
    """Write a QImage as PNG, atomically; OSError when Qt cannot encode it."""
    from sfcn_core.atomic import atomic_write_bytes

    buffer = QtCore.QBuffer()
    buffer.open(QtCore.QIODevice.WriteOnly)
    if not qimage.save(buffer, "PNG"):
        raise OSError(f"{path}: could not encode the PNG")
    atomic_write_bytes(path, bytes(buffer.data()))
