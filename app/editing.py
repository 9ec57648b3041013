"""The edit session: the labels a user paints on one mesh, with undo and redo of every edit (no Qt).

State, all per triangle of `Mesh.faces` (F of them) in the session's label ids (positions in ``names``):
- ``labels (F,)``: the edited labels, what the "edited labels" quantity shows and a save writes;
- ``scribbled (F,)``: the label each face was painted or filled with, -1 where none (later strokes win);
  they are the constraints of the refinement (`sfcn_core.corrections.Corrector`), which keeps them;
- ``base (F,)``: the labels the session started from (refined, predicted or ground truth), shown where
  nothing is painted until a refinement says otherwise;
- ``names``: the label names; ids 0..L-1 are those of the labels the session started from, ids the user
  adds follow; ``merged (n,)``: the id each id is shown as (itself unless merged into another; a merged id
  is never shown, painted or saved, and the refinement's answers go through it).

Every edit (a stroke, a fill, an erase, adding, renaming or merging a label) is one step; a step keeps the
faces it changed and their old and new values (not copies of the arrays), so undo and redo give back the
labels exactly. When refinement is on, a step's labels are first the painted ones (shown at once) and
become the refinement's when its answer for that step comes (`refine_request` / `apply_refined`); undo
then restores the refined labels the step replaced.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sfcn_core.errors import SFCNError

PAINT, FILL, ERASE = "paint", "fill", "erase"
TOOLS = (PAINT, FILL, ERASE)
MAX_STEPS = 500  # undo steps kept (each holds only the faces it changed)


class EditError(SFCNError, ValueError):
    """An edit that cannot be made (a label name that is empty, taken or would not survive a label file, an
    unknown label id, a merge of a label into itself); the message says which."""


@dataclass(frozen=True)
class Change:
    """Values of one (F,) array that a step changed: faces (K,), old (K,), new (K,)."""

    faces: np.ndarray
    old: np.ndarray
    new: np.ndarray

    @staticmethod
    def between(before: np.ndarray, after: np.ndarray) -> Change:
        faces = np.flatnonzero(before != after)
        return Change(faces, before[faces].copy(), after[faces].copy())

    def undo(self, values: np.ndarray) -> None:
        values[self.faces] = self.old

    def redo(self, values: np.ndarray) -> None:
        values[self.faces] = self.new

    def __bool__(self) -> bool:
        return bool(self.faces.size)


_EMPTY = Change(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))
_keys = itertools.count(1)


@dataclass
class Step:
    """One undoable edit. ``refined``: its labels are the refinement's answer for its scribbles."""

    kind: str  # "paint", "fill", "erase", "add label", "rename label", "merge labels"
    label: int = -1  # the label painted (paint, fill)
    labels: Change = _EMPTY
    scribbled: Change = _EMPTY
    names: tuple[tuple[str, ...], tuple[str, ...]] | None = None  # (before, after)
    merged: tuple[np.ndarray, np.ndarray] | None = None  # (before, after)
    refined: bool = False
    key: int = field(default_factory=lambda: next(_keys))


@dataclass(frozen=True)
class RefineRequest:
    """What the refinement needs for the session's scribbles: faces (S,) and labels (S,) in 0..n_labels-1.
    ``key``: the step it is for, ``revision``: the scribbles' revision when it was made."""

    key: int
    revision: int
    faces: np.ndarray
    labels: np.ndarray
    n_labels: int


def check_name(name: str) -> str:
    """A label name as a label file keeps it (one line, no leading digit, "+" or "-", no "/"), or `EditError`."""
    text = " ".join(str(name).split())
    if not text:
        raise EditError("a label name cannot be empty")
    if text[0] in "0123456789+-":
        raise EditError(f"label name {text!r}: it cannot start with a digit, '+' or '-' (a PSB label file would "
                        "read it as face indices)")
    if "/" in text:
        raise EditError(f"label name {text!r}: '/' separates the category from the name; use another character")
    return text


def extend_colours(colours: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) uint8: ``colours`` (k, 3) then, for ids k..n-1, palette colours ``colours`` does not use yet
    (cycling through the palette when all are used), so an added label stands out from the others."""
    from sfcn_core.labels import palette

    colours = np.asarray(colours, dtype=np.uint8).reshape(-1, 3)
    if n <= len(colours):
        return colours[:n].copy()
    table = palette(20)
    used = {tuple(c) for c in colours.tolist()}
    fresh = [c for c in table.tolist() if tuple(c) not in used] or table.tolist()
    extra = np.array([fresh[i % len(fresh)] for i in range(n - len(colours))], dtype=np.uint8)
    return np.concatenate([colours, extra])


class EditSession:
    """Edits of the labels of ``mesh`` (a `Mesh`), starting from ``base`` (F,) int ids (-1 = unlabelled) named
    ``names``. ``refinable``: the labels come from a segmentation whose probabilities the refinement uses
    (then `refine_request` says what to refine); False: painted faces simply take the painted label.
    ``category``: the category the names belong to (saved apart from them)."""

    def __init__(self, mesh, base, names, refinable: bool = False, category: str | None = None,
                 source: str = ""):
        base = np.asarray(base, dtype=np.int64)
        if base.shape != (mesh.n_faces,):
            raise ValueError(f"base labels: expected shape ({mesh.n_faces},), got {base.shape}")
        if base.size and base.max() >= len(names):
            raise ValueError(f"base labels: id {int(base.max())} has no name ({len(names)} names)")
        self.mesh = mesh
        self.base = base.copy()
        self.base.flags.writeable = False
        self.labels = base.copy()
        self.scribbled = np.full(mesh.n_faces, -1, np.int64)
        self.names: list[str] = [str(n) for n in names]
        self.merged = np.arange(len(self.names), dtype=np.int64)
        self.refinable = bool(refinable)
        self.category = category
        self.source = source  # the quantity the session started from, for the window's notes
        self.done: list[Step] = []
        self.undone: list[Step] = []
        self.revision = 0  # changes with every change of the scribbles or merges (refinement input)
        self._start_refined = True  # the labels started from need no refinement
        self._open: Step | None = None
        self._before: tuple[np.ndarray, np.ndarray] | None = None
        self._saved_key = 0
        self._tree = None
        self._adjacency = None
        self.diagonal = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0))) if mesh.n_vertices else 0.0

    def prepare(self) -> None:
        """Build what the brush searches (a KD-tree of face centroids, the face graph) now, not at the first
        dab (a worker thread may call it)."""
        from scipy.spatial import cKDTree

        if self._tree is None:
            self._tree = cKDTree(self.mesh.face_centroids)
        self._face_graph()

    # -- what is shown -----------------------------------------------------------------------
    @property
    def key(self) -> int:
        """The current step's key (0 before the first edit): what undo and redo move between."""
        if self._open is not None:
            return self._open.key
        return self.done[-1].key if self.done else 0

    @property
    def modified(self) -> bool:
        """Edits not saved since `mark_saved` (undoing back to the saved state is not a change)."""
        return self.key != self._saved_key

    def mark_saved(self) -> None:
        self._saved_key = self.key

    def visible_ids(self) -> np.ndarray:
        """(k,) ids not merged into another, in id order: the labels a palette offers and a save writes."""
        return np.flatnonzero(self.merged == np.arange(len(self.names)))

    def label_name(self, label: int) -> str:
        from sfcn_core.labels import strip_category

        return strip_category(self.names[label], self.category)

    def saved_labels(self) -> tuple[np.ndarray, list[str]]:
        """(labels (F,), names) as a file holds them: merged ids gone and the rest renumbered in order,
        names without the category; -1 stays unlabelled."""
        visible = self.visible_ids()
        lookup = np.full(len(self.names) + 1, -1, np.int64)
        lookup[visible] = np.arange(visible.size)
        labels = lookup[np.where(self.labels >= 0, self.labels, len(self.names))]
        return labels, [self.label_name(i) for i in visible]

    # -- geometry ----------------------------------------------------------------------------
    def brush_faces(self, point, radius: float, face: int | None = None) -> np.ndarray:
        """(K,) faces whose centroids lie within ``radius`` of ``point`` (3,) (world units); with ``face``
        (the face under the cursor) only those connected to it through faces of the ball, so a brush on one
        leg does not paint the other leg beside it. Whole file faces (a polygon's triangles go together)."""
        import scipy.sparse.csgraph as csgraph

        self.prepare()
        faces = np.asarray(self._tree.query_ball_point(np.asarray(point, float), float(radius)), np.int64)
        if face is not None and face >= 0:
            faces = np.union1d(faces, [face])
            if faces.size > 1:
                sub = self._face_graph()[faces][:, faces]
                _, component = csgraph.connected_components(sub, directed=False)
                faces = faces[component == component[np.searchsorted(faces, face)]]
        return self._whole_file_faces(faces)

    def brush_path(self, start, end, radius: float, face: int | None = None) -> np.ndarray:
        """(K,) the faces a brush of ``radius`` paints moving from ``start`` (3,) to ``end`` (3,), where the
        pointer landed on ``face``: `brush_faces` at ``end`` and at points every half radius between, each
        seeded at the face nearest to it (a fast drag jumps further than the brush is wide)."""
        start, end = np.asarray(start, float), np.asarray(end, float)
        faces = [self.brush_faces(end, radius, face)]
        steps = int(np.ceil(np.linalg.norm(end - start) / max(0.5 * radius, 1e-300)))
        if steps > 1:
            points = start + np.linspace(0.0, 1.0, steps + 1)[1:-1, None] * (end - start)
            _, nearest = self._tree.query(points)
            faces += [self.brush_faces(self.mesh.face_centroids[f], radius, int(f)) for f in nearest]
        return np.unique(np.concatenate(faces))

    def part_faces(self, face: int) -> np.ndarray:
        """(K,) the part under ``face``: the faces of its label connected to it through faces of that label."""
        import scipy.sparse.csgraph as csgraph

        label = self.labels[face]
        pairs = np.asarray(self.mesh.face_adjacency, np.int64).reshape(-1, 2)
        keep = (self.labels[pairs[:, 0]] == label) & (self.labels[pairs[:, 1]] == label)
        import scipy.sparse as sp

        n = self.mesh.n_faces
        a, b = pairs[keep].T
        graph = sp.coo_matrix((np.ones(a.size, np.int8), (a, b)), shape=(n, n)).tocsr()
        _, component = csgraph.connected_components(graph, directed=False)
        return self._whole_file_faces(np.flatnonzero(component == component[face]))

    def _face_graph(self):
        if self._adjacency is None:
            self._adjacency = self.mesh.face_adjacency_matrix
        return self._adjacency

    def _whole_file_faces(self, faces: np.ndarray) -> np.ndarray:
        mesh = self.mesh
        if mesh.n_source_faces == mesh.n_faces or faces.size == 0:
            return faces
        return np.flatnonzero(np.isin(mesh.source_face, mesh.source_face[faces]))

    # -- steps -------------------------------------------------------------------------------
    def _begin(self, kind: str) -> Step:
        if self._open is not None:
            self.end_stroke()
        self._open = Step(kind)
        self._before = (self.labels.copy(), self.scribbled.copy())
        return self._open

    def _end(self) -> Step | None:
        step, self._open = self._open, None
        if step is None:
            return None
        labels_before, scribbled_before = self._before
        self._before = None
        step.labels = Change.between(labels_before, self.labels)
        step.scribbled = Change.between(scribbled_before, self.scribbled)
        if not (step.labels or step.scribbled or step.names or step.merged is not None):
            if step.kind in TOOLS:
                return None  # a stroke that changed nothing is no step
        # names alone change no refinement; strokes and merges change its input
        step.refined = (not self.refinable or (step.refined and step.kind in TOOLS)  # answered while open
                        or (not step.scribbled and step.kind != "merge labels" and self._current_refined()))
        self.done.append(step)
        del self.done[:-MAX_STEPS]
        self.undone.clear()
        return step

    def _current_refined(self) -> bool:
        return self.done[-1].refined if self.done else self._start_refined

    def begin_stroke(self, tool: str, label: int = -1) -> None:
        """Start one stroke of ``tool`` (PAINT or ERASE; ``label`` for PAINT): every `stroke` until
        `end_stroke` is one step."""
        if tool not in (PAINT, ERASE):
            raise EditError(f"a stroke is painted or erased, not {tool!r}")
        if tool == PAINT:
            self._check_paintable(label)
        self._begin(tool).label = label

    def stroke(self, faces) -> np.ndarray:
        """Paint (or erase) ``faces`` (K,) in the open stroke; returns the faces whose shown label changed.
        Painted faces show their label at once; erased ones go back to the label they started with (until
        the refinement answers)."""
        step = self._open
        if step is None or step.kind not in (PAINT, ERASE):
            raise EditError("no stroke is open (begin_stroke first)")
        faces = np.asarray(faces, np.int64)
        if step.kind == PAINT:
            new = np.full(faces.size, step.label, np.int64)
            self.scribbled[faces] = step.label
        else:
            faces = faces[self.scribbled[faces] >= 0]
            self.scribbled[faces] = -1
            new = self._shown(self.base[faces])
        changed = faces[self.labels[faces] != new]
        self.labels[faces] = new
        if faces.size:
            self.revision += 1
            step.refined = False  # until the refinement answers for these scribbles
        return changed

    def end_stroke(self) -> Step | None:
        """Close the open stroke: one undo step (None when it changed nothing)."""
        if self._open is None or self._open.kind not in (PAINT, ERASE):
            return None
        return self._end()

    def fill(self, face: int, label: int) -> Step | None:
        """Paint the whole part under ``face`` (`part_faces`) with ``label``: one step."""
        self._check_paintable(label)
        faces = self.part_faces(face)
        self._begin(FILL).label = label
        if faces.size and not np.all(self.scribbled[faces] == label):
            self.scribbled[faces] = label
            self.labels[faces] = label
            self.revision += 1
        return self._end()

    def _shown(self, ids: np.ndarray) -> np.ndarray:
        return np.where(ids >= 0, self.merged[np.maximum(ids, 0)], -1)

    def _check_paintable(self, label: int) -> None:
        if not (0 <= label < len(self.names)) or self.merged[label] != label:
            raise EditError(f"label id {label} is not one of the labels to paint with")

    # -- label names -------------------------------------------------------------------------
    def _visible_names(self, without: int = -1) -> set[str]:
        return {self.label_name(i).casefold() for i in self.visible_ids() if i != without}

    def add_label(self, name: str) -> int:
        """A new label ``name`` (`check_name`; not a name in use): its id; one step."""
        name = check_name(name)
        if name.casefold() in self._visible_names():
            raise EditError(f"label name {name!r} is already in use (merge into that label instead)")
        step = self._begin("add label")
        before = tuple(self.names)
        self.names.append(name)
        self.merged = np.append(self.merged, len(self.names) - 1)
        step.names = (before, tuple(self.names))
        step.merged = (self.merged[:-1].copy(), self.merged.copy())
        self._end()
        return len(self.names) - 1

    def rename_label(self, label: int, name: str) -> None:
        """Call the label ``label`` ``name`` (not another label's name); one step."""
        self._check_paintable(label)
        name = check_name(name)
        if name.casefold() in self._visible_names(without=label):
            raise EditError(f"label name {name!r} is already in use (merge into that label instead)")
        if name == self.label_name(label):
            return
        step = self._begin("rename label")
        before = tuple(self.names)
        self.names[label] = name
        step.names = (before, tuple(self.names))
        self._end()

    def merge_labels(self, source: int, target: int) -> None:
        """Label ``source`` becomes ``target`` everywhere (faces, strokes, the refinement's answers); its
        name goes from the list. One step."""
        self._check_paintable(source)
        self._check_paintable(target)
        if source == target:
            raise EditError(f"label {self.label_name(source)!r} cannot be merged into itself")
        step = self._begin("merge labels")
        merged_before = self.merged.copy()
        self.merged[self.merged == source] = target
        self.labels[self.labels == source] = target
        self.scribbled[self.scribbled == source] = target
        step.merged = (merged_before, self.merged.copy())
        self.revision += 1
        self._end()

    # -- undo / redo -------------------------------------------------------------------------
    def can_undo(self) -> bool:
        return bool(self.done) and self._open is None

    def can_redo(self) -> bool:
        return bool(self.undone) and self._open is None

    def undo(self) -> Step | None:
        """Take back the latest step: labels, strokes and names exactly as before it. None: nothing to undo."""
        if self._open is not None:
            self.end_stroke()
        if not self.done:
            return None
        return self._move_step(self.done, self.undone, after=False)

    def redo(self) -> Step | None:
        """Make the latest undone step again, with the labels it had. None: nothing to redo."""
        if not self.undone or self._open is not None:
            return None
        return self._move_step(self.undone, self.done, after=True)

    def _move_step(self, source: list, target: list, after: bool) -> Step:
        """The latest step of ``source`` taken back (``after`` False) or made again (True), onto ``target``."""
        step = source.pop()
        (step.labels.redo if after else step.labels.undo)(self.labels)
        (step.scribbled.redo if after else step.scribbled.undo)(self.scribbled)
        if step.names is not None:
            self.names = list(step.names[int(after)])
        if step.merged is not None:
            self.merged = step.merged[int(after)].copy()
        target.append(step)
        self.revision += 1
        return step

    # -- refinement --------------------------------------------------------------------------
    def refine_request(self) -> RefineRequest | None:
        """What to refine now, or None when refinement is off or the shown labels are already the
        refinement's answer for the scribbles."""
        if not self.refinable:
            return None
        if self._open.refined if self._open is not None else self._current_refined():
            return None
        faces = np.flatnonzero(self.scribbled >= 0)
        return RefineRequest(self.key, self.revision, faces, self.scribbled[faces].copy(), len(self.names))

    def apply_refined(self, request: RefineRequest, result) -> np.ndarray | None:
        """The refinement's labels (F,) for ``request``: shown (through merges, every scribbled face keeping
        its label) when the request is for the current step; the step's labels become them when the
        scribbles did not change since (else a newer request follows). Returns the faces whose shown label
        changed, or None when the answer is for another step (it is dropped)."""
        if request.key != self.key:
            return None
        result = np.asarray(result, np.int64)
        if result.shape != self.labels.shape:
            raise ValueError(f"refined labels: expected shape {self.labels.shape}, got {result.shape}")
        new = self._shown(np.clip(result, -1, len(self.merged) - 1))
        painted = self.scribbled >= 0
        new[painted] = self.scribbled[painted]
        changed = np.flatnonzero(new != self.labels)
        exact = request.revision == self.revision
        if self._open is not None:
            self.labels[:] = new  # the open stroke's step takes its diff when it ends
            self._open.refined = exact
            return changed
        step = self.done[-1] if self.done else None
        if step is None:
            self.labels[:] = new
            self._start_refined = self._start_refined or exact
            return changed
        before = self.labels.copy()
        step.labels.undo(before)
        self.labels[:] = new
        step.labels = Change.between(before, self.labels)
        step.refined = step.refined or exact
        return changed


SAVE_SUFFIXES = (".ply", ".seg", "_labels.txt")  # what `save_edited` writes


def edited_made_by() -> list[str]:
    """The lines a file of edited labels carries (`sfcn_core.labels.write_labels`' ``made_by``)."""
    from sfcn_core import __version__

    return [f"sfcn {__version__}", "labels edited by hand in SFCN Viewer's edit mode"]


def save_edited(session: EditSession, path) -> Path:
    """Write the session's labels (`EditSession.saved_labels`, one per file face) to ``path`` as a labelled
    PLY, `.seg` or PSB `_labels.txt` by its name, atomically; each reads back by `sfcn_core.labels.read_labels`
    as saved (a `.seg` keeps ids only). Returns the path. Raises `EditError` naming the file for another
    name, a folder that is missing or not writable, or a `.seg` that would read back with shifted ids (no
    face of label 0 and some of label 1: the COSEG rule); `LabelError` for labels a PSB file cannot hold."""
    from sfcn_core.atomic import output_problem
    from sfcn_core.labels import write_labels

    path = Path(path)
    if not any(path.name.lower().endswith(suffix) for suffix in SAVE_SUFFIXES):
        raise EditError(f"{path}: save edited labels as one of {', '.join(SAVE_SUFFIXES)}")
    if not path.parent.is_dir():
        raise EditError(f"{path}: the folder {path.parent} does not exist")
    problem = output_problem(path)
    if problem is not None:
        raise EditError(f"{path}: {problem}")
    labels, names = session.saved_labels()
    labelled = labels[labels >= 0]
    if path.suffix.lower() == ".seg" and labelled.size and labelled.min() == 1:
        # a lone .seg with no 0 whose smallest id is 1 reads as 1-based (COSEG's): every id would shift
        raise EditError(f"{path}: no face has the first label ({names[0]!r}), so this .seg would read back "
                        "1-based with every id shifted; save as .ply or _labels.txt")
    try:
        write_labels(path, session.mesh, labels, names, session.category, made_by=edited_made_by())
    except OSError as exc:
        raise EditError(f"{path}: cannot be written ({exc.strerror or exc})") from None
    return path
