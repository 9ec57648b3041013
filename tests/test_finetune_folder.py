"""Fine-tuning the bundled model on a folder of corrected shapes (`sfcn finetune --shapes`): a category it
never saw gets a head of its own labels, every other category segments exactly as before; folders that do
not fit are refused in one line; a file whose new heads do not fit its labels is refused at load."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from _tiny_model import PSB19, SAMPLES
from safetensors.torch import load_file, save

from sfcn_core import cli, datasets, evaluate, metrics
from sfcn_core.finetune import FinetuneConfig, FinetuneError, finetune
from sfcn_core.labels import read_labels
from sfcn_core.model import SFCN, mesh_logits
from sfcn_core.models import ModelError, load_model, read_header
from sfcn_core.pipeline import load_models, prep_settings_for, segment
from sfcn_core.prepare import prepare_mesh
from sfcn_core.read_mesh import load_mesh

TRAIN_VASES = ["0001", "0002", "0003", "0004"]
TEST_VASE = "0010"


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def add_shapes(root, shapes, category=None):
    """The shapes with their ground truth, through `datasets.add_to_dataset` (the viewer's Add to dataset)."""
    for shape in shapes:
        mesh = load_mesh(shape.mesh_path)
        truth = read_labels(shape.label_path, mesh, seg_base=shape.seg_base)
        datasets.add_to_dataset(root, mesh, truth.labels, truth.names, category or shape.category, shape.shape_id)
    return root


@pytest.fixture(scope="module")
def vases(coseg_root):
    return {s.shape_id: s for s in datasets.discover(coseg_root / "Vases")}


@pytest.fixture(scope="module")
def bundled():
    return load_model(PSB19)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory, vases):
    """psb19 with a head for COSEG Vases (labels segment_0..3, none of them the model's), from 4 shapes."""
    base = tmp_path_factory.mktemp("new_category")
    folder = add_shapes(base / "corrected", [vases[i] for i in TRAIN_VASES])
    out = base / "vases.safetensors"
    report = finetune(FinetuneConfig(model=str(PSB19), out=str(out), shapes=str(folder),
                                     epochs=12, lr=3e-3, progress="none", threads=1))
    return out, report


def test_a_new_category_gets_a_head_of_its_own_labels_in_every_member(tuned, bundled):
    out, report = tuned
    model = load_model(out)
    n = len(bundled.label_names)
    assert model.label_names[:n] == bundled.label_names
    assert model.label_names[n:] == [f"Vases/segment_{k}" for k in range(4)]
    assert model.categories["Vases"] == list(range(n, n + 4))
    assert {c: ids for c, ids in model.categories.items() if c != "Vases"} == bundled.categories
    assert report["new_categories"] == {"Vases": model.label_names[n:]}
    assert report["shape_files"] == [f"Vases/{i}.off" for i in TRAIN_VASES]
    assert len(report["members"]) == 2
    for member, before in zip(model.net.members, bundled.net.members):
        head = member.head("Vases")
        assert tuple(head.out.weight.shape) == (4, member.channels["up"][-1])  # an output of its own size
        assert member.out.weight.shape == before.out.weight.shape  # the shared layer is the same size
        assert torch.equal(member.out.weight, before.out.weight)
        assert torch.equal(member.head("Human").out.weight, before.head("Human").out.weight)
        assert torch.count_nonzero(head.out.weight) > 0  # trained away from its zero start
    # the fine-tuning learned the training shapes well beyond where the zero head starts (every label alike)
    assert report["summary"]["train_after"] > report["summary"]["train_before"] + 0.3, report["summary"]


def test_the_new_head_segments_an_unseen_shape_of_its_category_in_its_label_names(tuned, vases):
    out, _ = tuned
    models = load_models([out])
    shape = vases[TEST_VASE]
    mesh = load_mesh(shape.mesh_path)
    seg = segment(mesh, models, category="vases")  # matched case-insensitively, as every category
    assert seg.category == "Vases" and seg.label_names == [f"Vases/segment_{k}" for k in range(4)]
    assert seg.probabilities.shape == (mesh.n_faces, 4)
    truth_file = read_labels(shape.label_path, mesh, seg_base=shape.seg_base)
    truth = evaluate.truth_ids(truth_file.labels, truth_file.names, seg.label_names, "Vases")
    accuracy = metrics.area_accuracy(mesh, seg.labels, truth)
    share = np.bincount(truth, weights=mesh.face_areas, minlength=5).max() / mesh.face_areas.sum()
    assert accuracy > share + 0.1 and accuracy > 0.75, (accuracy, share)  # more than one label everywhere
    # the automatic category knows the new one: a corrected shape is its own nearest in the index
    trained = load_mesh(vases[TRAIN_VASES[0]].mesh_path)
    assert segment(trained, models, graphcut=False).category == "Vases"


def test_every_other_category_segments_exactly_as_before(tuned, bundled):
    out, _ = tuned
    model = load_model(out)
    mesh = load_mesh(SAMPLES / "human_9.off")
    for category in ("Human", "Plier", "Vase"):
        before = segment(mesh, [bundled], category=category)
        after = segment(mesh, [model], category=category)
        np.testing.assert_array_equal(after.probabilities, before.probabilities)
        np.testing.assert_array_equal(after.labels, before.labels)
        assert after.label_names == before.label_names
    prepared = prepare_mesh(mesh, prep_settings_for(bundled))
    features = prepared.features
    shared = mesh_logits(model.net, features, prepared.pyramid)
    n = len(bundled.label_names)
    np.testing.assert_array_equal(shared[:, :n], mesh_logits(bundled.net, features, prepared.pyramid))
    assert not shared[:, n:].any()  # the shared layers give no logits for labels they were never trained on


def test_a_category_the_model_has_is_tuned_in_its_own_label_space(tmp_path, bundled, psb_root):
    human = [s for s in datasets.discover(psb_root / "Human")][:2]
    folder = add_shapes(tmp_path / "corrected", human)
    out = tmp_path / "human.safetensors"
    report = finetune(FinetuneConfig(model=str(PSB19), out=str(out), shapes=str(folder),
                                     epochs=2, lr=1e-3, progress="none", threads=1))
    model = load_model(out)
    assert model.label_names == bundled.label_names and model.categories == bundled.categories
    assert "new_categories" in report and report["new_categories"] == {}
    assert set(report["members"][0]) == {"Human"}
    for member, before in zip(model.net.members, bundled.net.members):
        assert not torch.equal(member.head("Human").out.weight, before.head("Human").out.weight.float())
        assert torch.equal(member.head("Plier").out.weight, before.head("Plier").out.weight)


def test_folders_that_do_not_fit_are_refused_in_one_line(tmp_path, vases, capsys):
    model = str(PSB19)
    out = str(tmp_path / "out.safetensors")
    # COSEG vases put under the model's Human: labels segment_k that Human does not have
    wrong = add_shapes(tmp_path / "wrong", [vases["0001"]], category="Human")
    assert cli.main(["finetune", model, "-o", out, "--shapes", str(wrong)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert "0001_labels.txt" in err and "segment_0" in err and "category Human" in err and "head" in err
    # a new category of one label has nothing to tell apart
    mesh = load_mesh(vases["0001"].mesh_path)
    datasets.add_to_dataset(tmp_path / "one", mesh, np.zeros(mesh.n_faces, np.int64), ["body"], "Blob", "1")
    with pytest.raises(FinetuneError, match="new category Blob has only the label body"):
        finetune(FinetuneConfig(model=model, out=out, shapes=str(tmp_path / "one"), progress="none"))
    (tmp_path / "empty").mkdir()
    assert cli.main(["finetune", model, "-o", out, "--shapes", str(tmp_path / "empty")]) == 2
    assert "no labelled meshes" in capsys.readouterr().err
    assert cli.main(["finetune", model, "-o", out, "--shapes", str(wrong), "--categories", "Teapot"]) == 2
    assert "no shapes of category Teapot" in capsys.readouterr().err
    assert cli.main(["finetune", model, "-o", out, "--shapes", str(wrong), "--dataset", str(wrong)]) == 2
    assert "not both" in capsys.readouterr().err
    assert not (tmp_path / "out.safetensors").exists()


def rewrite(src, dst, change) -> None:
    """A copy of the model file ``src`` whose metadata ``change(meta)`` edited (the tensors as they are)."""
    _, meta = read_header(src)
    change(meta)
    dst.write_bytes(save(load_file(src), metadata={k: json.dumps(v) for k, v in meta.items()}))


def test_a_file_whose_new_heads_do_not_fit_its_labels_is_refused(tuned, tmp_path):
    out, _ = tuned
    bad = tmp_path / "bad.safetensors"
    n = load_model(out).categories["Vases"][0]
    edits = {
        "labels of its own": lambda m: (m["categories"].update(Vases=[0, 1, 2, 3]),
                                        m["architecture"]["head_labels"].update(Vases=[0, 1, 2, 3])),
        "shared_labels must be an integer": lambda m: m["architecture"].update(shared_labels=10_000),
        "head_labels must give heads": lambda m: m["architecture"]["head_labels"].update(Teapot=[n]),
        "does not give": lambda m: m["architecture"].pop("head_labels"),
    }
    for message, change in edits.items():
        rewrite(out, bad, change)
        with pytest.raises(ModelError, match=message) as caught:
            load_model(bad)
        assert str(bad) in str(caught.value)


def test_the_new_category_keeps_its_shapes_labels_and_segments_with_them(tuned, vases):
    """The file holds a bank of the corrected shapes' network inputs and labels (a row per labelled work
    face, a seeded sample of them past `label_bank.MAX_ROWS`); a mesh of the category gets the geometric
    mean of its head's probabilities and the label shares of its 20 nearest bank faces, recomputed here with
    scipy's k-d tree."""
    from scipy.spatial import cKDTree

    from sfcn_core.models import LoadedModel

    out, _ = tuned
    model = load_model(out)
    assert set(model.banks) == {"Vases"} and set(load_model(PSB19).banks) == set()
    bank_x, bank_y = model.banks["Vases"]
    ids = model.categories["Vases"]
    from sfcn_core import label_bank

    work_faces = sum(prepare_mesh(load_mesh(vases[i].mesh_path), prep_settings_for(model)).work_mesh.n_faces
                     for i in TRAIN_VASES)  # every work face of the corrected shapes is labelled
    rows = min(work_faces, label_bank.MAX_ROWS)
    assert work_faces > label_bank.MAX_ROWS  # four shapes of 4,000 work faces: a sample of them
    assert bank_x.shape == (rows, model.architecture["in_channels"]) and set(np.unique(bank_y)) == set(ids)
    mesh = load_mesh(vases[TEST_VASE].mesh_path)
    seg = segment(mesh, [model], category="Vases", graphcut=False)
    head_only = LoadedModel(model.metadata, str(out), weights=model.weights)  # the same file without its bank
    plain = segment(mesh, [head_only], category="Vases", graphcut=False)
    mean, std = (np.asarray(model.metadata[k], np.float32) for k in ("input_mean", "input_std"))
    std = np.where(std > 1e-8, std, 1)
    from sfcn_core.pipeline import network_input

    query = (network_input(seg.prepared, model) - mean) / std
    _, nearest = cKDTree((bank_x - mean) / std).query(query, k=20)
    votes = np.stack([np.bincount(np.searchsorted(ids, bank_y[row]), minlength=4) for row in nearest]) + 0.5
    transferred = votes / votes.sum(axis=1, keepdims=True)
    expected = np.sqrt(plain.probabilities * transferred[seg.prepared.to_work])
    np.testing.assert_allclose(seg.probabilities, expected / expected.sum(axis=1, keepdims=True), atol=1e-5)
    assert not np.allclose(seg.probabilities, plain.probabilities, atol=1e-3)  # the bank moved them


def test_a_file_whose_bank_does_not_fit_is_refused(tuned, tmp_path):
    out, _ = tuned
    bad = tmp_path / "bad.safetensors"
    tensors, (_, meta) = load_file(out), read_header(out)
    fitting = lambda m: m  # noqa: E731 - the metadata as it is
    for message, change, edit in (
            ("label_bank.0.labels holds ids that are not labels of Vases", fitting,
             lambda t: t["label_bank.0.labels"].fill_(0)),
            (r"label_bank\.0\.features has shape \(\d+, 101\), the architecture needs \(7, 101\)",
             lambda m: m["label_banks"][0].update(rows=7), None),
            ("label_banks must be", lambda m: m["label_banks"][0].update(category="Teapot"), None),
            ("unexpected", lambda m: m.pop("label_banks"), None)):
        t = {k: v.clone() for k, v in tensors.items()}
        if edit is not None:
            edit(t)
        m = json.loads(json.dumps(meta))
        change(m)
        bad.write_bytes(save(t, metadata={k: json.dumps(v) for k, v in m.items()}))
        with pytest.raises(ModelError, match=message) as caught:
            load_model(bad)
        assert str(bad) in str(caught.value)


def test_with_heads_gives_new_labels_a_zero_head_and_leaves_the_shared_logits(psb_root):
    torch.manual_seed(0)
    net = SFCN(6, 5, 8, width=0.0625).eval()
    grown = net.with_heads(["New"], {"New": [5, 6, 7]}).eval()
    assert grown.n_labels == 8 and grown.shared_labels == 5
    assert grown.architecture()["head_labels"] == {"New": [5, 6, 7]}
    assert SFCN(**grown.architecture()).state_dict().keys() == grown.state_dict().keys()
    h = 4 ** 5
    x = torch.randn(1, h, 6)
    neighbours = [torch.randint(-1, h // 4 ** s, (h // 4 ** s, 8)) for s in range(5)]
    with torch.no_grad():
        shared, new = grown(x, neighbours), grown(x, neighbours, category="New")
        torch.testing.assert_close(shared[..., :5], net(x, neighbours), rtol=0, atol=0)
    assert not shared[..., 5:].any() and not new.any()  # a zero head: every new label alike
    with pytest.raises(ValueError, match="start at n_labels"):
        net.with_heads(["New"], {"New": [2, 3]})
