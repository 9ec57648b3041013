"""sfcn_core.datasets on the real PSB folder and on COSEG / labelled-PLY folders made from its files."""
from __future__ import annotations

import shutil
from collections import Counter

import pytest

from sfcn_core.datasets import DatasetError, Shape, discover, kfold, read_label_names, split
from sfcn_core.labels import read_labels, write_labelled_ply, write_seg
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")


@pytest.fixture(scope="module")
def psb_shapes(psb_root):
    return discover(psb_root)


def test_discover_psb(psb_shapes, psb_root):
    assert len(psb_shapes) == 304
    counts = Counter(s.category for s in psb_shapes)
    assert len(counts) == 19 and set(counts.values()) == {16}
    human = [s for s in psb_shapes if s.category == "Human"]
    assert [s.shape_id for s in human] == sorted((s.shape_id for s in human), key=int)
    first = human[0]
    assert first.mesh_path == psb_root / "Human" / f"{first.shape_id}.off"
    assert first.label_path == psb_root / "Human" / f"{first.shape_id}_labels.txt"
    assert set(first.label_names) == {"head", "torso", "upperarm", "lowerarm", "hand", "upperleg", "lowerleg", "foot"}
    assert discover(psb_root) == psb_shapes


def test_discover_coseg_and_labelled_ply_layouts(tmp_path):
    coseg = tmp_path / "Humans"
    (coseg / "shapes").mkdir(parents=True)
    (coseg / "gt").mkdir()
    plys = tmp_path / "exports"
    plys.mkdir()
    for name in ("human_9", "octopus_125"):
        mesh = load_mesh(SAMPLES / f"{name}.off")
        lab = read_labels(SAMPLES / f"{name}_labels.txt", mesh)
        shutil.copy(SAMPLES / f"{name}.off", coseg / "shapes" / f"{name}.off")
        write_seg(coseg / "gt" / f"{name}.seg", mesh, lab.labels)
        write_labelled_ply(plys / f"{name}.ply", mesh, lab.labels, lab.names)
    (plys / "unlabelled.off").write_text((SAMPLES / "glasses_52.off").read_text())
    # hidden files and folders are not shapes (the batch's walk, `read_mesh.mesh_files`, leaves them out too)
    (tmp_path / ".trash").mkdir()
    shutil.copy(plys / "human_9.ply", tmp_path / ".trash" / "human_9.ply")
    shutil.copy(plys / "human_9.ply", plys / ".human_9.ply.x1.part.ply")
    shapes = discover(tmp_path)
    assert [(s.category, s.shape_id) for s in shapes] == [
        ("Humans", "human_9"), ("Humans", "octopus_125"), ("exports", "human_9"), ("exports", "octopus_125")]
    assert shapes[0].label_path == coseg / "gt" / "human_9.seg"
    assert shapes[2].label_path == shapes[2].mesh_path
    human = load_mesh(SAMPLES / "human_9.off")
    assert shapes[2].label_names == read_labels(SAMPLES / "human_9_labels.txt", human).names
    assert shapes[0].label_names == [f"segment_{k}" for k in range(8)]
    for shape in shapes:  # every record loads into a mesh and matching labels
        mesh = load_mesh(shape.mesh_path)
        assert read_labels(shape.label_path, mesh).labels.min() >= 0


def test_discover_errors(tmp_path):
    with pytest.raises(DatasetError, match="no such folder"):
        discover(tmp_path / "absent")
    shutil.copy(SAMPLES / "glasses_52.off", tmp_path / "lonely.off")
    with pytest.raises(DatasetError) as err:
        discover(tmp_path)
    assert str(err.value).startswith(str(tmp_path)) and "no labelled meshes" in str(err.value)


def test_split_is_stratified_seeded_and_deterministic(psb_shapes):
    train, val = split(psb_shapes, (0.75, 0.25), seed=3)
    assert len(train) == 228 and len(val) == 76
    assert set(Counter(s.category for s in val).values()) == {4}
    assert not set(train) & set(val) and set(train) | set(val) == set(psb_shapes)
    assert split(psb_shapes, (0.75, 0.25), seed=3) == [train, val]
    assert split(list(reversed(psb_shapes)), (0.75, 0.25), seed=3) == [train, val]  # input order does not matter
    assert split(psb_shapes, (0.75, 0.25), seed=4)[1] != val
    # a category's split does not depend on the other categories present
    humans = [s for s in psb_shapes if s.category == "Human"]
    assert split(humans, (0.75, 0.25), seed=3)[1] == [s for s in val if s.category == "Human"]
    three = split(psb_shapes, (0.5, 0.3, 0.2), seed=0)
    assert [len(p) for p in three] == [152, 95, 57]
    with pytest.raises(DatasetError):
        split(psb_shapes, (0.5, 0.4))


def test_kfold_covers_every_shape_once_balanced_by_category(psb_shapes):
    folds = kfold(psb_shapes, k=5, seed=1)
    assert len(folds) == 5
    tested = [s for _, test in folds for s in test]
    assert sorted(map(str, (s.mesh_path for s in tested))) == sorted(map(str, (s.mesh_path for s in psb_shapes)))
    for train, test in folds:
        assert not set(train) & set(test) and len(train) + len(test) == 304
        per_category = Counter(s.category for s in test)
        assert set(per_category.values()) <= {3, 4}
    assert max(len(t) for _, t in folds) - min(len(t) for _, t in folds) <= 1
    assert kfold(psb_shapes, k=5, seed=1) == folds
    assert kfold(psb_shapes, k=5, seed=2) != folds
    with pytest.raises(DatasetError):
        kfold(psb_shapes, k=1)


def test_discover_coseg_decides_the_seg_base_per_folder(coseg_root):
    shapes = discover(coseg_root)
    assert Counter(s.category for s in shapes) == {"Vases": 252, "Chairs": 337, "Aliens": 169}
    assert {s.seg_base for s in shapes} == {1}
    for category, n_labels in (("Vases", 4), ("Chairs", 3), ("Aliens", 4)):
        names = set()
        for s in shapes:
            if s.category == category:
                names.update(s.label_names)
        # 1-based ids 1..n are segment_0..segment_<n-1>, in every file, with or without part 1
        assert names == {f"segment_{k}" for k in range(n_labels)}, category
    vase = next(s for s in shapes if s.category == "Vases" and s.shape_id == "0002")  # a vase without part 1
    mesh = load_mesh(vase.mesh_path)
    truth = read_labels(vase.label_path, mesh, seg_base=vase.seg_base)
    assert truth.labels.min() >= 1 and "1-based" in truth.seg_rule


def test_shape_records_and_label_names(tmp_path):
    seg = tmp_path / "x.seg"
    seg.write_text("1\n2\n3\n")  # 1-based: three segments
    assert read_label_names(seg) == ["segment_0", "segment_1", "segment_2"]
    shape = Shape(SAMPLES / "plier_214.off", SAMPLES / "plier_214_labels.txt", "Plier", "214")
    assert len(shape.label_names) >= 2
