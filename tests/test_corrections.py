"""Corrections by strokes (`sfcn_core.corrections`), scribble files (`sfcn_core.scribbles`) and
`sfcn segment --scribbles` as a user runs it (subprocesses; the labelled PLY read back by trimesh)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.csgraph

from sfcn_core import graphcut
from sfcn_core.corrections import CorrectionError, Corrector
from sfcn_core.labels import read_labels
from sfcn_core.mesh import from_arrays
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path
from sfcn_core.scribbles import ScribbleError, read_scribbles, write_scribbles

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = resource_path("samples")


@pytest.fixture(scope="module")
def human():
    mesh = load_mesh(SAMPLES / "human_9.off")
    truth = read_labels(SAMPLES / "human_9_labels.txt", mesh)
    return mesh, truth.labels, truth.names


def soft_truth(truth, n_labels, right=0.86):
    """Probabilities (F, L) that favour the true label (``right``), the rest spread evenly."""
    p = np.full((truth.size, n_labels), (1.0 - right) / (n_labels - 1))
    p[np.arange(truth.size), truth] = right
    return p


def one_part(mesh, truth, label):
    """The faces (P,) of the largest connected part of ``label``."""
    faces = np.flatnonzero(truth == label)
    graph = mesh.face_adjacency_matrix[faces][:, faces]
    _, component = scipy.sparse.csgraph.connected_components(graph, directed=False)
    return faces[component == np.bincount(component).argmax()]


def centre_stroke(mesh, part, hops=2):
    """The face of ``part`` farthest (in face steps) from its border and its neighbours within ``hops``."""
    inside = np.zeros(mesh.n_faces, dtype=bool)
    inside[part] = True
    pairs = mesh.face_adjacency
    crossing = pairs[inside[pairs[:, 0]] != inside[pairs[:, 1]]]
    border = np.unique(np.where(inside[crossing[:, 0]], crossing[:, 0], crossing[:, 1]))
    steps = scipy.sparse.csgraph.dijkstra(mesh.face_adjacency_matrix, indices=border, unweighted=True, min_only=True)
    centre = part[np.argmax(steps[part])]
    ring = scipy.sparse.csgraph.dijkstra(mesh.face_adjacency_matrix, indices=[centre], unweighted=True, limit=hops)
    return np.flatnonzero(np.isfinite(ring) & inside)


def faces_far_from(mesh, faces, hops):
    steps = scipy.sparse.csgraph.dijkstra(mesh.face_adjacency_matrix, indices=faces, unweighted=True, min_only=True,
                                          limit=hops)
    return ~np.isfinite(steps)


# -- the corrector -----------------------------------------------------------------------------
def test_no_strokes_is_the_plain_graph_cut(human):
    mesh, truth, names = human
    rng = np.random.default_rng(0)
    p = soft_truth(truth, len(names), right=0.5) + rng.uniform(0, 0.4, size=(truth.size, len(names)))
    costs = graphcut.label_costs_from_adjacency(np.eye(len(names), k=1, dtype=bool), 1.5)
    for label_costs in (None, costs):
        corrector = Corrector(mesh, p, label_costs)
        for smoothness in (0.0, 1.0, 3.0):
            expected = graphcut.Refiner(mesh, p, label_costs=label_costs).refine(smoothness)
            got = corrector.refine(np.zeros(0, np.int64), np.zeros(0, np.int64), smoothness)
            assert got.dtype == np.int64 and np.array_equal(got, expected)
    # the smoothness matters, so the comparison above could fail
    assert not np.array_equal(corrector.refine([], [], 0.0), corrector.refine([], [], 3.0))


def test_every_scribbled_face_keeps_its_label(human):
    mesh, truth, names = human
    rng = np.random.default_rng(1)
    p = soft_truth(truth, len(names))
    corrector = Corrector(mesh, p, n_labels=len(names) + 1)  # one label the user added
    faces = rng.choice(mesh.n_faces, size=60, replace=False)
    labels = rng.integers(0, len(names) + 1, size=faces.size)
    # a face given twice: the last label wins
    faces = np.r_[faces, faces[:5]]
    labels = np.r_[labels, (labels[:5] + 1) % (len(names) + 1)]
    for smoothness in (0.0, 3.0, 30.0):
        got = corrector.refine(faces, labels, smoothness)
        assert got.shape == (mesh.n_faces,) and got.dtype == np.int64
        assert np.array_equal(got[faces[5:]], labels[5:])
        assert got.min() >= 0 and got.max() <= len(names)
    # the added label (no probability anywhere) is where it was painted and near there only
    added = got == len(names)
    painted_added = faces[5:][labels[5:] == len(names)]
    assert painted_added.size and added[painted_added].all()
    assert not added[faces_far_from(mesh, painted_added, hops=12)].any()


@pytest.mark.parametrize("mistake", ["runner-up", "confident"])
def test_one_stroke_relabels_a_wrong_part_and_nothing_far_away(human, mistake):
    """A real PSB human whose hand the "network" calls lower arm: with the hand as its runner-up, or as
    confidently as it calls the real lower arm. A stroke of a few faces in the middle of the hand."""
    mesh, truth, names = human
    hand, lowerarm = names.index("hand"), names.index("lowerarm")
    part = one_part(mesh, truth, hand)
    p = soft_truth(truth, len(names))
    if mistake == "runner-up":
        p[part] = 0.02
        p[part, lowerarm], p[part, hand] = 0.6, 0.26
    else:
        p[part] = p[np.flatnonzero(truth == lowerarm)[0]]
    corrector = Corrector(mesh, p)
    plain = corrector.plain(3.0)
    areas = mesh.face_areas
    assert areas[part][plain[part] == hand].sum() < 0.05 * areas[part].sum()  # the cut alone keeps the mistake
    stroke = centre_stroke(mesh, part)
    assert 3 <= stroke.size < 0.3 * part.size
    got = corrector.refine(stroke, np.full(stroke.size, hand), 3.0)
    relabelled = areas[part][got[part] == hand].sum() / areas[part].sum()
    assert relabelled > 0.75
    # elsewhere: nothing changes beyond a few face rings of the part
    far = faces_far_from(mesh, part, hops=3)
    assert far.sum() > 0.9 * mesh.n_faces
    assert np.array_equal(got[far], plain[far])


def test_strokes_on_a_double_sided_mesh_correct_both_sides_as_one(human):
    """The hand mistake of the test above on a double-sided copy (each triangle twice, the second reversed):
    the strokes are cut on its surface (`repair.surface_of`), so a stroke on either side gives the one-sided
    answer on both."""
    mesh, truth, names = human
    hand, lowerarm = names.index("hand"), names.index("lowerarm")
    part = one_part(mesh, truth, hand)
    p = soft_truth(truth, len(names))
    p[part] = 0.02
    p[part, lowerarm], p[part, hand] = 0.6, 0.26
    n = mesh.n_faces
    double = from_arrays(mesh.vertices, np.r_[mesh.faces, mesh.faces[:, ::-1]])
    one_sided, both = Corrector(mesh, p), Corrector(double, np.r_[p, p])
    np.testing.assert_array_equal(both.plain(3.0), np.r_[one_sided.plain(3.0), one_sided.plain(3.0)])
    stroke = centre_stroke(mesh, part)
    wanted = one_sided.refine(stroke, np.full(stroke.size, hand), 3.0)
    assert np.mean(wanted[part] == hand) > 0.75
    for painted in (stroke, stroke + n):  # the front or the back
        np.testing.assert_array_equal(both.refine(painted, np.full(stroke.size, hand), 3.0), np.r_[wanted, wanted])
    label, gain = both.boost(stroke + n, np.full(stroke.size, hand), 3.0)
    one_label, one_gain = one_sided.boost(stroke, np.full(stroke.size, hand), 3.0)
    np.testing.assert_array_equal(label, np.r_[one_label, one_label])
    np.testing.assert_allclose(gain, np.r_[one_gain, one_gain])
    # a triangle and its twin painted with two labels: each has its own (every scribbled face does), and the
    # surface triangle they share takes the last, as one face painted twice would
    got = both.refine([0, n], [lowerarm, hand], 3.0)
    assert (got[0], got[n]) == (lowerarm, hand)
    np.testing.assert_array_equal(got[1:n], one_sided.refine([0], [hand], 3.0)[1:])


def test_a_stroke_of_the_label_already_there_changes_little(human):
    mesh, truth, names = human
    corrector = Corrector(mesh, soft_truth(truth, len(names), right=0.5))
    plain = corrector.plain(3.0)
    part = one_part(mesh, truth, names.index("torso"))
    stroke = centre_stroke(mesh, part)
    got = corrector.refine(stroke, plain[stroke], 3.0)
    assert np.count_nonzero(got != plain) < 0.01 * mesh.n_faces


def test_bad_inputs_raise_correction_error(human):
    mesh, truth, names = human
    p = soft_truth(truth, len(names))
    corrector = Corrector(mesh, p, n_labels=len(names) + 2)
    bad = [
        ([mesh.n_faces], [0]),  # face out of range
        ([-1], [0]),
        ([0], [len(names) + 2]),  # label out of range
        ([0], [-1]),
        ([0, 1], [0]),  # lengths differ
        ([[0]], [[0]]),  # not 1-D
        (np.array([0.5]), [0]),  # not integers
    ]
    for faces, labels in bad:
        with pytest.raises(CorrectionError):
            corrector.refine(faces, labels, 3.0)
    with pytest.raises(CorrectionError):
        corrector.refine([0], [0], -1.0)
    with pytest.raises(CorrectionError):
        Corrector(mesh, p[:-1])
    with pytest.raises(CorrectionError):
        Corrector(mesh, p, n_labels=len(names) - 1)
    assert issubclass(CorrectionError, ValueError)


# -- scribble files ----------------------------------------------------------------------------
def test_scribble_file_round_trip(tmp_path):
    names = ["Plier/center", "Plier/handle", "Plier/edge"]
    faces = np.array([5, 0, 7603, 12], dtype=np.int64)
    labels = np.array([2, 0, 1, 2], dtype=np.int64)
    path = tmp_path / "s.txt"
    write_scribbles(path, faces, labels, names, comment="plier_214 strokes")
    # an independent reader sees the documented format: '# comment', then '<face> <name>' lines
    text = path.read_text().splitlines()
    assert text[0] == "# plier_214 strokes"
    rows = [line.split() for line in text[1:]]
    assert [int(f) for f, _ in rows] == faces.tolist() and all(len(r) == 2 for r in rows)
    assert [name for _, name in rows] == ["edge", "center", "handle", "edge"]
    back = read_scribbles(path, 7604)
    assert back.faces.tolist() == faces.tolist() and back.label_ids(names).tolist() == labels.tolist()
    # with the prefix, blank lines, comments and a repeated face (the last line wins, in its place)
    path.write_text("\n# note\n5 Plier/handle  # was edge\n\n0 center\n5 edge\n")
    back = read_scribbles(path, 7604)
    assert back.faces.tolist() == [0, 5] and back.label_ids(names).tolist() == [0, 2]
    assert back.lines.tolist() == [5, 6]
    with pytest.raises(ScribbleError, match="no such scribble file"):
        read_scribbles(tmp_path / "missing.txt", 10)
    with pytest.raises(ScribbleError, match=r"line 2: unknown label 'wing' \(labels: center, handle, edge\)"):
        path.write_text("0 edge\n1 wing\n")
        read_scribbles(path, 10).label_ids(names)


def test_scribbles_spread_over_a_polygons_triangles():
    from sfcn_core.mesh import from_polygons

    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], dtype=float)
    mesh = from_polygons(vertices, np.array([0, 1, 2, 3, 1, 4, 5, 2]), np.array([4, 4]))
    assert mesh.n_source_faces == 2 and mesh.n_faces == 4
    from sfcn_core.scribbles import Scribbles

    scribbles = Scribbles(faces=np.array([1]), names=["b"], lines=np.array([1]), path="s.txt")
    triangles, labels = scribbles.triangles(mesh, scribbles.label_ids(["a", "b"]))
    assert triangles.tolist() == np.flatnonzero(mesh.source_face == 1).tolist() and labels.tolist() == [1, 1]


# -- the command line --------------------------------------------------------------------------
def sfcn(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT, env=dict(os.environ),
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("line, problem", [
    ("12", "expected '<face> <label>', got 1 fields"),
    ("12 edge extra", "got 3 fields"),
    ("1.5 edge", "is not an integer"),
    ("7604 edge", "face 7604 is out of range"),
    ("-1 edge", "face -1 is out of range"),
])
def test_segment_refuses_a_bad_scribble_line(tmp_path, line, problem):
    scribbles = tmp_path / "s.txt"
    scribbles.write_text(f"# strokes\n3 edge\n{line}\n")
    done = sfcn("segment", SAMPLES / "plier_214.off", "--scribbles", scribbles, "-o", tmp_path / "out.ply")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"sfcn: error: {scribbles}: line 3: ") and problem in lines[0]
    assert not (tmp_path / "out.ply").exists()


def test_segment_refuses_scribbles_for_a_batch(tmp_path):
    scribbles = tmp_path / "s.txt"
    scribbles.write_text("3 edge\n")
    done = sfcn("segment", SAMPLES / "plier_214.off", SAMPLES / "human_9.off", "--scribbles", scribbles,
                "-o", tmp_path / "out")
    assert done.returncode == 2 and "--scribbles is for one mesh" in done.stderr
    assert done.stderr.count("\n") == 1


def ply_labels(path):
    """The per-face labels of a labelled PLY, read by trimesh (not our reader)."""
    import trimesh

    return np.asarray(trimesh.load(str(path), process=False).metadata["_ply_raw"]["face"]["data"]["label"]).ravel()


def test_segment_with_scribbles(tmp_path):
    """The bundled model on a sample plier; an unknown label is refused after the segmentation, naming the
    line; good strokes are kept in the labelled PLY (read by trimesh) and reported."""
    mesh_path = SAMPLES / "plier_214.off"
    plain_out, out = tmp_path / "plain.ply", tmp_path / "out.ply"
    done = sfcn("segment", mesh_path, "--category", "Plier", "-o", plain_out, "--json")
    assert done.returncode == 0, done.stderr
    plain = ply_labels(plain_out)
    names = json.loads(done.stdout)["label_names"]
    scribbles = tmp_path / "s.txt"
    scribbles.write_text("0 edge\n1 Plier/wing\n")
    done = sfcn("segment", mesh_path, "--category", "Plier", "--scribbles", scribbles, "-o", out)
    assert done.returncode == 2 and f"{scribbles}: line 2: unknown label 'Plier/wing'" in done.stderr
    assert not out.exists()
    # paint 30 faces of one label with another label
    rng = np.random.default_rng(0)
    source, target = int(np.bincount(plain).argmax()), int(np.bincount(plain).argmax() + 1) % len(names)
    painted = rng.choice(np.flatnonzero(plain == source), size=30, replace=False)
    write_scribbles(scribbles, painted, np.full(painted.size, target), names)
    done = sfcn("segment", mesh_path, "--category", "Plier", "--scribbles", scribbles, "-o", out, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    got = ply_labels(out)
    assert (got[painted] == target).all()
    changed = int(np.count_nonzero(got != plain))
    assert report["scribbles"] == {"file": str(scribbles), "painted": 30, "changed": changed} and changed >= 30
    counts = np.bincount(got, minlength=len(names))
    assert report["labels"] == {name: int(c) for name, c in zip(names, counts)}
