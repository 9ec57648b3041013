"""The automatic category over two models, as `sfcn segment` runs it with both bundled: the real psb19 beside
a tiny real COSEG model (Vases, Chairs) whose category index holds psb19's shapes as others (the
`category.arbiter`). A COSEG mesh goes to the COSEG model, a PSB mesh to psb19, a mesh of neither is not
confident; `$SFCN_MODELS_DIR` stands in for resources/models in the library and the command line."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import fast_simplification
import numpy as np
import pytest
import trimesh
from _tiny_model import COSEG, PSB19, SAMPLES, tiny_coseg_model_path

from sfcn_core import category, models
from sfcn_core.mesh import from_arrays
from sfcn_core.pipeline import load_models, segment
from sfcn_core.read_mesh import load_mesh

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def both():
    """[tiny COSEG, psb19], in the order bundled_model_paths lists coseg.safetensors and psb19.safetensors."""
    return load_models([tiny_coseg_model_path(), PSB19])


@pytest.fixture
def models_dir(tmp_path, monkeypatch):
    """A models folder holding both, named as $SFCN_MODELS_DIR (this process and those it starts)."""
    folder = tmp_path / "models"
    folder.mkdir()
    (folder / "coseg.safetensors").symlink_to(tiny_coseg_model_path())
    (folder / "psb19.safetensors").symlink_to(PSB19)
    monkeypatch.setenv(models.MODELS_DIR_ENV, str(folder))
    return folder


def _torus():
    t = trimesh.creation.torus(1.0, 0.3, major_sections=96, minor_sections=48)
    return from_arrays(np.asarray(t.vertices, dtype=np.float64), np.asarray(t.faces, dtype=np.int64))


def test_the_coseg_index_arbitrates_and_holds_psb19s_shapes(both):
    coseg, psb19 = both
    index = coseg.metadata["category_index"]
    assert set(index["others"]) == set(psb19.categories) and len(index["others"]) == 19
    assert index["categories"].count("Vases") == 2 and index["categories"].count("Human") == 16
    assert category.arbiter(both) == 0 and category.arbiter(both[::-1]) == 1
    assert category.arbiter([psb19]) is None and category.arbiter([psb19, psb19]) is None
    with pytest.raises(category.CategoryIndexError, match="Chairs"):  # another model's own category
        category.with_others(psb19.metadata["category_index"], index, ["Chairs"])


def test_each_mesh_goes_to_the_model_of_its_category(both):
    coseg, psb19 = both
    vase = segment(load_mesh(COSEG / "Vases" / "shapes" / "0001.obj"), both, graphcut=False)
    assert vase.category == "Vases" and vase.model is coseg and vase.category_confident
    assert all(name.startswith("Vases/segment_") for name in vase.label_names) and len(vase.label_names) == 4
    human = segment(load_mesh(SAMPLES / "human_9.off"), both, graphcut=False)
    assert human.category == "Human" and human.model is psb19 and human.category_confident
    # one distribution over every category of the models that admit the mesh: both for the subdivided
    # COSEG vase, psb19 alone for the sample human (5,274 triangles: not subdivided)
    for seg, cats in ((vase, set(psb19.categories) | set(coseg.categories)), (human, set(psb19.categories))):
        assert set(seg.category_scores) == cats
        assert sum(seg.category_scores.values()) == pytest.approx(1.0, abs=1e-9)
        assert seg.category == max(seg.category_scores, key=seg.category_scores.get)
    torus = segment(_torus(), both, graphcut=False)
    assert not torus.category_confident


def test_a_model_of_meshes_of_few_triangles_is_no_candidate_for_a_bigger_mesh(both, tmp_path):
    """The tiny COSEG model was trained on COSEG shapes only, all subdivided by the preparation, and its
    index says so; psb19's does not. For a PSB vase (not subdivided) the automatic choice is psb19's alone,
    the very choice psb19 makes by itself; a PSB shape brought to COSEG's resolution is subdivided, and
    both models compete for it again; with the COSEG model alone it is still a candidate."""
    coseg, psb19 = both
    assert coseg.metadata["category_index"]["subdivided"] is True  # recorded by `sfcn train`
    assert "subdivided" not in psb19.metadata["category_index"]
    assert not category.admits(coseg, False) and category.admits(coseg, True)
    assert category.admits(psb19, False) and category.admits(psb19, True)
    big = load_mesh(ROOT.parent / "shared" / "data" / "psb" / "Vase" / "362.off")
    seg = segment(big, both, graphcut=False)
    assert not seg.prepared.subdivided and seg.model is psb19
    alone = segment(big, psb19, graphcut=False)
    assert seg.category == alone.category == "Vase"
    assert seg.category_scores == pytest.approx(alone.category_scores, abs=1e-12)  # no COSEG category in it
    points, tri = fast_simplification.simplify(big.vertices, big.faces, target_reduction=1 - 1200 / big.n_faces)
    decimated = from_arrays(np.asarray(points, np.float64), np.asarray(tri, np.int64).reshape(-1, 3))
    few = segment(decimated, both, graphcut=False)
    assert few.prepared.subdivided and set(few.category_scores) == set(psb19.categories) | set(coseg.categories)
    only = segment(big, [coseg], graphcut=False)  # no other model left: the COSEG model still answers
    assert only.model is coseg and only.category in coseg.categories
    # the flag is read as a boolean or refused when the model is written
    bad = {**coseg.metadata, "category_index": {**coseg.metadata["category_index"], "subdivided": "yes"}}
    with pytest.raises(models.ModelError, match="subdivided must be true or false"):
        models.save_model(tmp_path / "bad.safetensors", coseg.net, bad)


def test_sfcn_segment_loads_the_model_of_few_triangles_only_for_a_mesh_it_may_judge(tmp_path, monkeypatch,
                                                                                    capsys):
    """Without --category, `sfcn segment` reads the COSEG model (its header says it is one of meshes of few
    triangles) only once the repaired mesh turns out to be subdivided: a PSB vase is segmented without it,
    a COSEG vase with it, and with --category Vases it is loaded whatever the mesh."""
    import shutil

    from sfcn_core import cli, pipeline

    def models_folder(name: str) -> Path:  # a COSEG file of its own: none of the models this process loaded
        folder = tmp_path / name
        folder.mkdir()
        shutil.copy(tiny_coseg_model_path(), folder / "coseg.safetensors")
        (folder / "psb19.safetensors").symlink_to(PSB19)
        monkeypatch.setenv(models.MODELS_DIR_ENV, str(folder))
        return folder / "coseg.safetensors"

    def loaded() -> bool:
        return any(key[0] == str(coseg_copy) for key in pipeline._LOADED)

    def run(mesh, *more) -> dict:
        assert cli.main(["segment", str(mesh), "-o", str(tmp_path / "out.ply"), "--json", *more]) == 0
        return json.loads(capsys.readouterr().out)

    coseg_copy = models_folder("models")
    big = ROOT.parent / "shared" / "data" / "psb" / "Vase" / "362.off"
    report = run(big)
    assert report["category"] == "Vase" and not loaded()
    assert "Vases" not in report["category_scores"]
    report = run(COSEG / "Vases" / "shapes" / "0001.obj")
    assert report["category"] == "Vases" and loaded()
    assert {"Vases", "Vase"} <= set(report["category_scores"])
    coseg_copy = models_folder("models_given")
    report = run(big, "--category", "Vases")
    assert report["category"] == "Vases" and report["category_scores"] is None and loaded()


def test_the_joint_choice_is_the_arbiters_then_the_others_share(both):
    """`joint_choice` by hand: the arbiter's probabilities for its own categories, the rest of its mass in
    proportion to psb19's scores."""
    coseg, psb19 = both
    descriptor = np.asarray(coseg.metadata["category_index"]["descriptors"][0])  # a Chairs shape
    choices = [category.category_scores(m, descriptor[None], np.ones(1), None, None) for m in both]
    k, choice = category.joint_choice(both, choices)
    full = category.judge(coseg.metadata["category_index"], descriptor).scores
    rest = 1 - full["Chairs"] - full["Vases"]
    expected = {"Chairs": full["Chairs"], "Vases": full["Vases"],
                **{c: rest * v for c, v in choices[1].scores.items()}}
    assert choice.scores == pytest.approx(expected, abs=1e-9)
    assert (k, choice.category) == (0, "Chairs") and choice.confident == choices[0].confident
    # without the arbiter (psb19 beside a copy of itself) the best score of each wins, as before
    k, alone = category.joint_choice([psb19, psb19], [choices[1], choices[1]])
    assert k == 0 and alone.scores == pytest.approx(choices[1].scores) and alone.confident == choices[1].confident


def test_models_dir_replaces_the_bundled_folder(models_dir, tmp_path):
    assert models.bundled_model_paths() == [models_dir / "coseg.safetensors", models_dir / "psb19.safetensors"]
    from sfcn_core import cli

    assert cli._bundled_model_files() == models.bundled_model_paths()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    vase = COSEG / "Vases" / "shapes" / "0003.obj"
    done = subprocess.run([sys.executable, "-m", "sfcn_core.cli", "segment", str(vase), "--category", "vases",
                           "-o", str(tmp_path / "v.ply"), "--json"], capture_output=True, text=True, env=env,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["category"] == "Vases" and report["label_names"] == [f"Vases/segment_{k}" for k in range(4)]
    assert sum(report["labels"].values()) == load_mesh(vase).n_source_faces
    helped = subprocess.run([sys.executable, "-m", "sfcn_core.cli", "segment", "--help"], capture_output=True,
                            text=True, env=env, timeout=60)
    line = " ".join(helped.stdout.split()).split("categories of the bundled models (--category): ")[1]
    assert {"Vases", "Chairs", "Human", "Vase"} <= set(line.split(", "))
