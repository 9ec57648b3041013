"""The automatic category of the bundled PSB model (psb19) on real meshes unlike its training shapes: a SCAPE human
(another source, pose and resolution) is Human and confident, a shape of no PSB category is not confident;
the scores are probabilities; the calibration is the index's own leave-one-out; `sfcn segment --json` and
its one-line warning say the same."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from _tiny_model import PSB19
from scipy.spatial.distance import cdist

from sfcn_core import category
from sfcn_core.mesh import from_arrays
from sfcn_core.pipeline import load_models, network_input, segment
from sfcn_core.read_mesh import load_mesh

ROOT = Path(__file__).resolve().parents[1]
HUMAN = ROOT.parent / "shared" / "data" / "human_other" / "Human" / "scape__mesh013.obj"


@pytest.fixture(scope="module")
def bundled():
    """[psb19]: its own classifier (tests/test_category_models.py has it beside a COSEG model)."""
    return load_models([PSB19])


def _torus():
    t = trimesh.creation.torus(1.0, 0.3, major_sections=96, minor_sections=48)
    return from_arrays(np.asarray(t.vertices, dtype=np.float64), np.asarray(t.faces, dtype=np.int64))


def _choice(model, seg):
    """The bundled model's own `CategoryChoice` for a segmentation's prepared mesh, computed again."""
    prepared = seg.prepared
    return category.judge(model.metadata["category_index"], category.shape_descriptor(
        network_input(prepared, model), prepared.work_mesh.face_areas))


def _independent_nearest(index, descriptor, projection=None):
    """{category: distance to its nearest training shape} by scipy, channels standardised (and projected)."""
    mean, std = np.asarray(index["mean"]), np.asarray(index["std"])
    w = np.eye(len(mean)) if projection is None else projection
    d = cdist(((np.asarray(descriptor) - mean) / std)[None] @ w, (np.asarray(index["descriptors"]) - mean) / std @ w)[0]
    cats = np.asarray(index["categories"])
    return {c: float(d[cats == c].min()) for c in dict.fromkeys(index["categories"])}


def test_a_human_from_elsewhere_is_human_and_confident(bundled):
    seg = segment(load_mesh(HUMAN), bundled, graphcut=False)
    assert seg.category == "Human" and seg.category_confident
    assert set(seg.category_scores) == set(bundled[0].categories)
    assert sum(seg.category_scores.values()) == pytest.approx(1.0, abs=1e-9)
    assert all(0 <= v <= 1 for v in seg.category_scores.values())
    choice = _choice(bundled[0], seg)
    assert seg.category_scores == pytest.approx(choice.scores, abs=1e-9)
    # the probabilities rank the categories as their nearest training shapes in the discriminant space do
    index = bundled[0].metadata["category_index"]
    descriptor = category.shape_descriptor(network_input(seg.prepared, bundled[0]), seg.prepared.work_mesh.face_areas)
    projected = _independent_nearest(index, descriptor, category.calibrate(index).projection)
    assert sorted(projected, key=projected.get) == sorted(choice.scores, key=lambda c: -choice.scores[c])
    # and the distance the confidence reads is the standardised one
    nearest = _independent_nearest(index, descriptor)
    assert min(nearest.values()) == pytest.approx(choice.distance) and choice.distance <= choice.max_distance
    assert seg.category_scores["Human"] > 0.5


def test_a_shape_of_no_category_is_not_confident(bundled):
    seg = segment(_torus(), bundled, graphcut=False)
    assert not seg.category_confident
    assert sum(seg.category_scores.values()) == pytest.approx(1.0, abs=1e-9)
    choice = _choice(bundled[0], seg)
    assert choice.distance > choice.max_distance  # far from every training shape of every category


def test_the_calibration_is_the_index_leave_one_out(bundled):
    index = bundled[0].metadata["category_index"]
    calibration = category.calibrate(index)
    mean, std = np.asarray(index["mean"]), np.asarray(index["std"])
    z = (np.asarray(index["descriptors"]) - mean) / std
    d = cdist(z, z)
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    assert calibration.max_distance == pytest.approx(
        category.FIT_MARGIN * np.quantile(nearest, category.FIT_QUANTILE))
    # the temperature is the leave-one-out likelihood's best: neither half nor twice it does better
    zw = z @ calibration.projection
    dw = cdist(zw, zw)
    np.fill_diagonal(dw, np.inf)
    cats = np.asarray(index["categories"])
    names = list(dict.fromkeys(index["categories"]))
    per_category = np.stack([dw[:, cats == c].min(axis=1) for c in names], axis=1)
    own = np.array([names.index(c) for c in cats])

    def nll(t):
        logp = -per_category / t - np.log(np.exp(-per_category / t).sum(axis=1, keepdims=True))
        return -logp[np.arange(len(own)), own].mean()

    t = calibration.temperature
    assert t > 0 and nll(t) <= min(nll(t / 2), nll(2 * t))
    # a shape left out of the index is given the category of its nearest remaining shape (in the
    # discriminant space that index's own calibration fits)
    for k in (0, 100, 200, 303):
        rest = {**index, "descriptors": [row for i, row in enumerate(index["descriptors"]) if i != k],
                "categories": [c for i, c in enumerate(index["categories"]) if i != k]}
        choice = category.judge(rest, index["descriptors"][k])
        w = category.calibrate(rest).projection
        rest_z = (np.asarray(rest["descriptors"]) - mean) / std
        assert choice.category == rest["categories"][cdist(z[k:k + 1] @ w, rest_z @ w)[0].argmin()]
        assert sum(choice.scores.values()) == pytest.approx(1.0)


def sfcn(*args, timeout=300):
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    return subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "automatic choice is a guess" in line]


def test_segment_json_reports_the_scores_and_warns_once_when_not_confident(tmp_path):
    torus = tmp_path / "torus.off"
    t = trimesh.creation.torus(1.0, 0.3, major_sections=96, minor_sections=48)
    t.export(torus)
    done = sfcn("segment", torus, "-o", tmp_path / "torus.ply", "--json", "--no-graphcut")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["category_given"] is False and report["category_confident"] is False
    scores = report["category_scores"]
    assert sum(scores.values()) == pytest.approx(1.0, abs=1e-3) and report["category"] == max(scores, key=scores.get)
    (line,) = _warnings(done.stderr)
    top = sorted(scores, key=lambda c: -scores[c])[:3]
    assert line.startswith(f"sfcn: warning: {torus}: ") and "--category" in line
    assert all(f"{c} {scores[c]:.2f}" in line for c in top)

    human = sfcn("segment", HUMAN, "-o", tmp_path / "human.ply", "--json", "--no-graphcut")
    assert human.returncode == 0, human.stderr
    report = json.loads(human.stdout)
    assert report["category"] == "Human" and report["category_confident"] is True
    assert _warnings(human.stderr) == []


def test_segment_json_says_when_the_category_was_given(tmp_path):
    done = sfcn("segment", HUMAN, "--category", "teddy", "-o", tmp_path / "t.ply", "--json", "--no-graphcut")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["category"] == "Teddy" and report["category_given"] is True
    assert report["category_scores"] is None and report["category_confident"] is True
    assert _warnings(done.stderr) == []
