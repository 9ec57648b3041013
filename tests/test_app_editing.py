"""The edit session without a window (`app.editing`): brush, fill and eraser on a real mesh, undo and redo
restoring labels and names exactly, adding, renaming and merging labels, the files a save writes read back
by `sfcn_core.labels.read_labels` (and the PLY by trimesh), and `sfcn_core.datasets.add_to_dataset` found
by `discover`."""
from __future__ import annotations

import numpy as np
import pytest

from app.editing import ERASE, PAINT, EditError, EditSession, save_edited
from sfcn_core.datasets import DatasetError, add_to_dataset, discover, free_shape_id
from sfcn_core.labels import LabelError, read_labels, write_labels
from sfcn_core.mesh import from_polygons
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")


@pytest.fixture(scope="module")
def human():
    mesh = load_mesh(SAMPLES / "human_9.off")
    return mesh, read_labels(SAMPLES / "human_9_labels.txt", mesh)


def session_of(human, **kw) -> EditSession:
    mesh, truth = human
    return EditSession(mesh, truth.labels, truth.names, category="Human", **kw)


def state(s: EditSession):
    return s.labels.copy(), s.scribbled.copy(), list(s.names), s.merged.copy()


def assert_state(s: EditSession, expected) -> None:
    labels, scribbled, names, merged = expected
    np.testing.assert_array_equal(s.labels, labels)
    np.testing.assert_array_equal(s.scribbled, scribbled)
    assert s.names == names
    np.testing.assert_array_equal(s.merged, merged)


def test_brush_paints_a_connected_ball_of_faces(human):
    mesh, truth = human
    s = session_of(human)
    centroids = mesh.face_centroids
    face = int(np.flatnonzero(truth.labels == truth.names.index("head"))[0])
    radius = 0.05 * float(np.linalg.norm(mesh.vertices.max(0) - mesh.vertices.min(0)))
    faces = s.brush_faces(centroids[face], radius, face)
    distance = np.linalg.norm(centroids - centroids[face], axis=1)
    assert face in faces and faces.size > 10
    assert np.all(distance[faces] <= radius)  # inside the ball ...
    assert faces.size <= np.count_nonzero(distance <= radius)  # ... and only the part joined to the face
    torso = truth.names.index("torso")
    s.begin_stroke(PAINT, torso)
    changed = s.stroke(faces)
    s.end_stroke()
    assert np.all(s.labels[faces] == torso) and np.all(s.scribbled[faces] == torso)
    np.testing.assert_array_equal(np.sort(changed), np.sort(faces[truth.labels[faces] != torso]))
    untouched = np.setdiff1d(np.arange(mesh.n_faces), faces)
    np.testing.assert_array_equal(s.labels[untouched], truth.labels[untouched])


def test_brush_path_covers_the_way_between_two_dabs(human):
    mesh, truth = human
    s = session_of(human)
    centroids = mesh.face_centroids
    torso = np.flatnonzero(truth.labels == truth.names.index("torso"))
    a, b = torso[np.argmin(centroids[torso, 1])], torso[np.argmax(centroids[torso, 1])]  # far apart
    radius = 0.2 * float(np.linalg.norm(centroids[a] - centroids[b]))
    path = s.brush_path(centroids[a], centroids[b], radius, int(b))
    ends = np.union1d(s.brush_faces(centroids[a], radius, int(a)), s.brush_faces(centroids[b], radius, int(b)))
    middle = int(torso[np.argmin(np.linalg.norm(centroids[torso] - (centroids[a] + centroids[b]) / 2, axis=1))])
    distance = np.linalg.norm(centroids[middle] - (centroids[a] + centroids[b]) / 2)
    assert distance < radius / 2, "the torso's middle face lies near the chord"
    assert middle in path and middle not in ends
    # nothing far from the segment: every face lies within a radius of it (+ the seed snapping, half a radius)
    t = np.clip((centroids[path] - centroids[a]) @ (centroids[b] - centroids[a])
                / np.sum((centroids[b] - centroids[a]) ** 2), 0, 1)
    closest = centroids[a] + t[:, None] * (centroids[b] - centroids[a])
    assert np.all(np.linalg.norm(centroids[path] - closest, axis=1) <= 1.5 * radius + 1e-9)


def test_fill_takes_the_connected_part_under_the_face(human):
    mesh, truth = human
    s = session_of(human)
    hand = truth.names.index("hand")
    hands = np.flatnonzero(truth.labels == hand)
    step = s.fill(int(hands[0]), truth.names.index("foot"))
    filled = step.labels.faces
    # one hand of the two: connected, every face of it, no face of another label
    assert 0 < filled.size < hands.size and np.all(truth.labels[filled] == hand)
    assert np.all(s.labels[filled] == truth.names.index("foot"))
    adjacency = mesh.face_adjacency
    inside = np.isin(adjacency, filled)
    crossing = adjacency[inside[:, 0] != inside[:, 1]]
    outer = np.where(np.isin(crossing[:, 0], filled), crossing[:, 1], crossing[:, 0])
    assert np.all(truth.labels[outer] != hand)  # the part's border meets only other labels


def test_undo_redo_restore_every_step_exactly(human):
    mesh, truth = human
    s = session_of(human)
    rng = np.random.default_rng(3)
    diagonal = float(np.linalg.norm(mesh.vertices.max(0) - mesh.vertices.min(0)))
    states = [state(s)]
    elbow = s.add_label("elbow")
    states.append(state(s))
    for k in range(12):
        face = int(rng.integers(mesh.n_faces))
        kind = ("paint", "fill", "erase")[k % 3]
        if kind == "fill":
            s.fill(face, int(rng.choice(s.visible_ids())))
        else:
            s.begin_stroke(PAINT if kind == "paint" else ERASE, elbow if k % 2 else 0)
            for _ in range(4):  # a drag: several dabs, one step
                face = int(rng.integers(mesh.n_faces))
                s.stroke(s.brush_faces(mesh.face_centroids[face], 0.04 * diagonal, face))
            s.end_stroke()
        states.append(state(s))
        if k == 5:
            s.rename_label(elbow, "knee")
            states.append(state(s))
        if k == 8:
            s.merge_labels(truth.names.index("lowerarm"), truth.names.index("upperarm"))
            states.append(state(s))
    # steps that changed nothing are no steps: count what was recorded
    distinct = [states[0]] + [b for a, b in zip(states, states[1:])
                              if not all(np.array_equal(x, y) for x, y in zip(a, b))]
    assert len(s.done) == len(distinct) - 1
    assert s.modified
    for expected in reversed(distinct[:-1]):
        assert s.undo() is not None
        assert_state(s, expected)
    assert s.undo() is None and not s.modified
    np.testing.assert_array_equal(s.labels, truth.labels)
    for expected in distinct[1:]:
        assert s.redo() is not None
        assert_state(s, expected)
    assert s.redo() is None
    # a new edit after an undo drops the redo branch
    s.undo()
    s.fill(0, 0)
    assert not s.can_redo()


def test_eraser_takes_strokes_back(human):
    mesh, truth = human
    s = session_of(human)
    head = np.flatnonzero(truth.labels == truth.names.index("head"))[:50]
    s.begin_stroke(PAINT, truth.names.index("foot"))
    s.stroke(head)
    s.end_stroke()
    s.begin_stroke(ERASE)
    s.stroke(head[:20])
    s.end_stroke()
    np.testing.assert_array_equal(s.labels[head[:20]], truth.labels[head[:20]])  # back to where they started
    assert np.all(s.scribbled[head[:20]] == -1) and np.all(s.scribbled[head[20:]] == truth.names.index("foot"))


def test_label_names_add_rename_merge_and_refusals(human):
    _, truth = human
    s = session_of(human)
    lower, upper = truth.names.index("lowerarm"), truth.names.index("upperarm")
    s.merge_labels(lower, upper)
    assert not np.any(s.labels == lower) and lower not in s.visible_ids()
    labels, names = s.saved_labels()
    assert "lowerarm" not in names and len(names) == len(truth.names) - 1
    assert names[labels[truth.labels == lower][0]] == "upperarm"
    np.testing.assert_array_equal(np.array(names)[labels], np.where(
        truth.labels == lower, "upperarm", np.array(truth.names)[truth.labels]))
    with pytest.raises(EditError, match="not one of the labels"):
        s.begin_stroke(PAINT, lower)  # merged away
    with pytest.raises(EditError, match="already in use"):
        s.add_label("Head")
    with pytest.raises(EditError, match="digit"):
        s.add_label("2nd arm")
    with pytest.raises(EditError, match="empty"):
        s.add_label("  ")
    with pytest.raises(EditError, match="into itself"):
        s.merge_labels(upper, upper)
    with pytest.raises(EditError, match="already in use"):
        s.rename_label(upper, "torso")
    s.rename_label(upper, "arm")
    assert s.saved_labels()[1][s.saved_labels()[0][truth.labels == upper][0]] == "arm"


@pytest.mark.parametrize("name", ["edited.ply", "edited.seg", "edited_labels.txt"])
def test_saved_files_read_back_equal(human, tmp_path, name):
    import trimesh

    mesh, truth = human
    s = session_of(human)
    knee = s.add_label("knee")
    s.fill(int(np.flatnonzero(truth.labels == truth.names.index("foot"))[0]), knee)
    s.merge_labels(truth.names.index("lowerarm"), truth.names.index("hand"))
    path = save_edited(s, tmp_path / name)
    assert path.is_file() and not list(tmp_path.glob(".*.part"))  # atomic: no temporary left
    labels, names = s.saved_labels()
    back = read_labels(path, mesh)
    np.testing.assert_array_equal(back.labels, labels)
    if not name.endswith(".seg"):  # a .seg holds ids only
        assert back.names == names and "knee" in names and "lowerarm" not in names
    if name.endswith(".ply"):
        loaded = trimesh.load(path, process=False)
        assert len(loaded.faces) == mesh.n_source_faces
        raw = loaded.metadata["_ply_raw"]["face"]["data"]["label"]
        np.testing.assert_array_equal(np.asarray(raw).reshape(-1), mesh.to_source_faces(labels))


def test_save_refuses_a_bad_name_or_folder(human, tmp_path):
    s = session_of(human)
    with pytest.raises(EditError, match="one of .ply, .seg, _labels.txt"):
        save_edited(s, tmp_path / "edited.obj")
    with pytest.raises(EditError, match="does not exist"):
        save_edited(s, tmp_path / "missing" / "edited.ply")
    mesh, truth = human
    s = EditSession(mesh, np.where(truth.labels == 0, 1, truth.labels), truth.names)  # no face of label 0
    with pytest.raises(EditError, match="read back 1-based"):
        save_edited(s, tmp_path / "edited.seg")
    assert not (tmp_path / "edited.seg").exists()
    s.begin_stroke(PAINT, 0)
    s.stroke([7])
    s.end_stroke()
    np.testing.assert_array_equal(read_labels(save_edited(s, tmp_path / "edited.seg"), mesh).labels, s.labels)


def test_psb_writer_keeps_polygons_and_refuses_unlabelled_faces(tmp_path):
    """A quad mesh: the label file counts its quads (file faces), one label per quad."""
    grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0), indexing="ij"), -1).reshape(-1, 2)
    vertices = np.c_[grid, np.zeros(len(grid))]
    quads = np.array([[i * 3 + j, (i + 1) * 3 + j, (i + 1) * 3 + j + 1, i * 3 + j + 1]
                      for i in range(3) for j in range(2)]).reshape(-1)
    mesh = from_polygons(vertices, quads, np.full(6, 4))
    per_quad = np.array([0, 0, 1, 1, 2, 0])
    write_labels(tmp_path / "q_labels.txt", mesh, mesh.from_source_faces(per_quad), ["a", "b", "c", "unused"])
    back = read_labels(tmp_path / "q_labels.txt", mesh)
    assert back.names == ["a", "b", "c", "unused"]
    np.testing.assert_array_equal(mesh.to_source_faces(back.labels), per_quad)
    lines = (tmp_path / "q_labels.txt").read_text().splitlines()
    assert lines == ["a", "1 2 6", "b", "3 4", "c", "5", "unused"]
    with pytest.raises(LabelError, match="1 faces are unlabelled"):
        write_labels(tmp_path / "u_labels.txt", mesh, mesh.from_source_faces(np.array([0, 0, 1, 1, -1, 0])), ["a", "b"])
    assert not (tmp_path / "u_labels.txt").exists()


def test_add_to_dataset_is_found_by_discover_and_never_overwrites(human, tmp_path):
    import trimesh

    mesh, truth = human
    s = session_of(human)
    s.rename_label(truth.names.index("head"), "skull")
    labels, names = s.saved_labels()
    mesh_path, label_path = add_to_dataset(tmp_path, mesh, labels, names, "Mannequin", "9")
    assert (mesh_path, label_path) == (tmp_path / "Mannequin" / "9.off", tmp_path / "Mannequin" / "9_labels.txt")
    shapes = discover(tmp_path)
    assert [(sh.category, sh.shape_id, sh.mesh_path, sh.label_path) for sh in shapes] == [
        ("Mannequin", "9", mesh_path, label_path)]
    assert shapes[0].label_names == names and "skull" in names
    written = load_mesh(mesh_path)
    np.testing.assert_allclose(written.vertices, mesh.vertices, rtol=0, atol=0)
    np.testing.assert_array_equal(written.faces, mesh.faces)
    np.testing.assert_array_equal(read_labels(label_path, written).labels, labels)
    assert len(trimesh.load(mesh_path, process=False).faces) == mesh.n_faces
    before = label_path.read_bytes()
    with pytest.raises(DatasetError, match="already exists"):
        add_to_dataset(tmp_path, mesh, np.zeros_like(labels), names, "Mannequin", "9")
    assert label_path.read_bytes() == before
    assert free_shape_id(tmp_path, "Mannequin", "9") == "9_2"
    add_to_dataset(tmp_path, mesh, np.zeros_like(labels), names, "Mannequin", "9", overwrite=True)
    assert np.all(read_labels(label_path, written).labels == 0)
    with pytest.raises(DatasetError, match="cannot be a file or folder name"):
        add_to_dataset(tmp_path, mesh, labels, names, "../up", "9")


def test_a_dataset_of_edits_trains_a_model_of_its_new_category(tmp_path):
    """Learning from corrections, the path that exists today: shapes added with new label names form a new
    category that `sfcn train` (the Train dialog's command) learns, with exactly those label names."""
    import subprocess
    import sys

    from sfcn_core.models import load_model

    root = tmp_path / "corrections"
    for stem in ("octopus_125", "glasses_52"):  # the two smallest samples: a short training
        mesh = load_mesh(SAMPLES / f"{stem}.off")
        s = EditSession(mesh, np.full(mesh.n_faces, -1), [])
        upper = s.add_label("upper")
        lower = s.add_label("lower")
        z = mesh.face_centroids[:, 1]
        s.begin_stroke(PAINT, upper)
        s.stroke(np.flatnonzero(z >= np.median(z)))
        s.end_stroke()
        s.begin_stroke(PAINT, lower)
        s.stroke(np.flatnonzero(z < np.median(z)))
        s.end_stroke()
        labels, names = s.saved_labels()
        add_to_dataset(root, mesh, labels, names, "Halves", stem)
    out = tmp_path / "model"
    result = subprocess.run([sys.executable, "-m", "sfcn_core.cli", "train", str(root), "--out", str(out),
                             "--epochs", "1", "--width", "0.125", "--work-faces", "600", "--threads", "1",
                             "--progress", "none", "--val-fraction", "0.5"],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    model = load_model(out / "model.safetensors")
    assert model.label_names == ["Halves/upper", "Halves/lower"]
    assert model.categories == {"Halves": [0, 1]}
