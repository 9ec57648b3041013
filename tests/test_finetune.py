"""`sfcn finetune --add-shapes`: heads trained on shapes from other sources than the model's dataset (the
SCAPE and FAUST humans of ../shared/data/human_other, in PSB Human's label names)."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from _tiny_model import tiny_model_path

from sfcn_core import cli
from sfcn_core.finetune import FinetuneConfig, FinetuneError, added_shapes, finetune
from sfcn_core.labels import read_label_names, read_labels
from sfcn_core.models import load_model
from sfcn_core.read_mesh import load_mesh

OTHER = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "human_other" / "Human"
HUMANS = ("scape__mesh013", "faust__tr_reg_000")


def other_humans(root: Path) -> Path:
    """root/Human/<name>.obj + <name>_labels.txt: one SCAPE and one FAUST human, copied."""
    (root / "Human").mkdir(parents=True)
    for name in HUMANS:
        for f in (f"{name}.obj", f"{name}_labels.txt"):
            shutil.copy(OTHER / f, root / "Human" / f)
    return root


def test_human_other_shapes_read_as_psb_human_labels(tmp_path, psb_root):
    folder = other_humans(tmp_path / "other")
    model = load_model(tiny_model_path())
    shapes = added_shapes([folder], model, ["Human"])
    assert [s.shape_id for s in shapes] == sorted(HUMANS) and {s.category for s in shapes} == {"Human"}
    psb_names = set(read_label_names(psb_root / "Human" / "1_labels.txt"))
    for shape in shapes:
        mesh = load_mesh(shape.mesh_path)
        labels = read_labels(shape.label_path, mesh)
        # every face carries one of PSB Human's eight names, and the body has all eight parts
        assert set(labels.names) == psb_names
        assert labels.labels.shape == (mesh.n_faces,) and labels.labels.min() >= 0
        counts = np.bincount(labels.labels, minlength=len(labels.names))
        assert (counts > 0).all()
    # a label file with a name the model has not got for the category is refused, naming the file
    bad = folder / "Human" / f"{HUMANS[0]}_labels.txt"
    bad.write_text(bad.read_text().replace("upperarm", "arm", 1))
    with pytest.raises(FinetuneError, match=f"{HUMANS[0]}_labels.txt.*arm"):
        added_shapes([folder], model, ["Human"])
    with pytest.raises(FinetuneError, match="no labelled shape"):
        added_shapes([folder], model, ["Plier"])


def test_finetune_trains_the_head_on_the_added_shapes_too(tmp_path, capsys):
    model_path = tiny_model_path()
    folder = other_humans(tmp_path / "other")
    out = tmp_path / "human.safetensors"
    report = finetune(FinetuneConfig(model=str(model_path), out=str(out), categories=["Human"],
                                     add_shapes=[str(folder)], epochs=2, progress="none", threads=1))
    row = report["members"][0]["Human"]
    base = load_model(model_path).metadata["training"]
    own = sum(s.startswith("Human/") for s in base["train_shapes"] + base["val_shapes"])
    assert row["added"] == len(HUMANS) and row["shapes"] == own + len(HUMANS)
    assert report["add_shapes"] == [str(folder)]
    assert load_model(out).net.head_categories == ["Human"]
    # the command line passes the folders on, and refuses a folder with nothing to add in one line
    empty = tmp_path / "empty" / "Plier"
    empty.mkdir(parents=True)
    assert cli.main(["finetune", str(model_path), "-o", str(tmp_path / "h2.safetensors"), "--categories",
                     "Human", "--add-shapes", str(empty.parent), "--progress", "none"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(empty.parent) in err
