"""Training for real on small PSB meshes: it learns, resumes exactly, reports JSON lines, runs under torchrun."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from sfcn_core import cli
from sfcn_core.labels import adjacent_label_names, read_labels
from sfcn_core.model import mesh_logits
from sfcn_core.models import combine_models, load_model
from sfcn_core.prepare import PREPARE_VERSION, PrepSettings, prepare_mesh, work_labels
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path
from sfcn_core.train import TrainConfig, TrainError, train
from sfcn_core.train_data import label_space, select_shapes

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = resource_path("samples")
# (category, id): small PSB meshes that ship in resources/samples
TINY = [("Octopus", "125"), ("Glasses", "52"), ("Plier", "214")]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory, psb_root) -> Path:
    """A PSB-layout folder <Category>/<id>.off + <id>_labels.txt of four small real PSB meshes."""
    root = tmp_path_factory.mktemp("tiny_psb")
    for category, shape_id in TINY:
        (root / category).mkdir()
        stem = f"{category.lower()}_{shape_id}"
        shutil.copy(SAMPLES / f"{stem}.off", root / category / f"{shape_id}.off")
        shutil.copy(SAMPLES / f"{stem}_labels.txt", root / category / f"{shape_id}_labels.txt")
    for name in ("58.off", "58_labels.txt"):  # a second Glasses, so that category has a validation shape
        shutil.copy(psb_root / "Glasses" / name, root / "Glasses" / name)
    return root


def config(dataset, out, **kw) -> TrainConfig:
    base = dict(dataset=str(dataset), out=str(out), epochs=2, width=0.125, work_faces=800, progress="none",
                val_fraction=0.0, augment=1, threads=1)
    base.update(kw)
    return TrainConfig(**base)


def work_accuracy(model, shape) -> float:
    """Area-weighted accuracy of a loaded model on a shape's work mesh, logits restricted to its category."""
    mesh = load_mesh(shape.mesh_path)
    prepared = prepare_mesh(mesh, PrepSettings.from_dict(model.metadata["prep_settings"]))
    labels = read_labels(shape.label_path, mesh)
    truth = work_labels(prepared, labels.labels)
    ids = model.category_label_ids(shape.category)
    logits = mesh_logits(model.net, prepared.features, prepared.pyramid)[:, ids]
    names = [model.label_names[i].split("/", 1)[1] for i in ids]
    predicted = np.array([labels.names.index(names[k]) for k in logits.argmax(1)])
    area = prepared.work_mesh.face_areas
    return float(area[predicted == truth].sum() / area.sum())


def test_label_space_is_the_union_of_category_labels(tiny_dataset):
    shapes, _, _ = select_shapes(config(tiny_dataset, "unused"))
    names, categories, colours = label_space(shapes)
    assert sorted(categories) == ["Glasses", "Octopus", "Plier"]
    assert all(n.split("/", 1)[0] in categories for n in names) and len(colours) == len(names)
    glasses = [names[i] for i in categories["Glasses"]]
    assert set(glasses) == {f"Glasses/{n}" for n in read_labels(
        tiny_dataset / "Glasses" / "52_labels.txt", load_mesh(tiny_dataset / "Glasses" / "52.off")).names}
    # ids are consecutive and disjoint per category
    assert sorted(i for ids in categories.values() for i in ids) == list(range(len(names)))


def test_a_tiny_model_overfits_real_meshes(tiny_dataset, tmp_path):
    out = tmp_path / "run"
    result = train(config(tiny_dataset, out, epochs=40, width=0.25, categories=["Octopus", "Glasses"],
                          augment=1, work_faces=1000))
    history = result["history"]
    assert history[-1]["loss"] < 0.25 * history[0]["loss"]
    model = load_model(out / "model.safetensors")
    assert set(model.categories) == {"Octopus", "Glasses"}
    shapes, _, _ = select_shapes(config(tiny_dataset, out, categories=["Octopus", "Glasses"]))
    accuracies = [work_accuracy(model, s) for s in shapes]
    assert min(accuracies) > 0.95, accuracies
    meta = model.metadata
    assert meta["training"]["epoch"] == 40 and meta["work_faces"] == 1000
    assert meta["training"]["train_shapes"] == ["Glasses/52.off", "Glasses/58.off", "Octopus/125.off"]
    # the label pairs that meet on the training shapes, for the graph cut's label costs
    met = set()
    for s in shapes:
        mesh = load_mesh(s.mesh_path)
        met |= {tuple(sorted(model.label_names.index(f"{s.category}/{n}") for n in pair))
                for pair in adjacent_label_names(mesh, read_labels(s.label_path, mesh))}
    assert meta["label_adjacency"] == [list(p) for p in sorted(met)] and len(met) >= 3


def test_resume_continues_exactly_where_it_stopped(tiny_dataset, tmp_path, capsys):
    whole, split = tmp_path / "whole", tmp_path / "split"
    settings = dict(val_fraction=0.5, augment=2)
    train(config(tiny_dataset, whole, epochs=3, **settings))
    train(config(tiny_dataset, split, epochs=2, **settings))
    assert json.loads((split / "state.json").read_text())["epoch"] == 2
    with pytest.raises(TrainError, match="already holds a training run"):
        train(config(tiny_dataset, split, epochs=3, **settings))
    with pytest.raises(TrainError, match="width"):
        train(config(tiny_dataset, split, epochs=3, resume=True, **dict(settings, width=0.25)))
    capsys.readouterr()
    train(config(tiny_dataset, split, epochs=3, resume=True, progress="jsonl", **settings))
    a, b = load_file(str(whole / "last.safetensors")), load_file(str(split / "last.safetensors"))
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    ha = [json.loads(line) for line in (whole / "history.jsonl").read_text().splitlines()]
    hb = [json.loads(line) for line in (split / "history.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in hb] == [1, 2, 3]
    for ra, rb in zip(ha, hb):
        assert ra["loss"] == rb["loss"] and ra["val_accuracy"] == rb["val_accuracy"]
    # the resumed run printed only epoch 3, as JSON lines
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    epochs = [r for r in lines if r["event"] == "epoch"]
    assert [r["epoch"] for r in epochs] == [3]
    steps = [r for r in lines if r["event"] == "step"]
    assert len(steps) == 3 and all(r["epoch"] == 3 for r in steps)  # one Glasses is for validation
    for r in steps + epochs:
        assert {"event", "epoch", "step", "loss", "train_accuracy", "val_accuracy", "seconds"} <= r.keys()
        assert np.isfinite(r["loss"]) and r["seconds"] >= 0
    assert epochs[0]["val_accuracy"] == hb[2]["val_accuracy"] and 0 <= epochs[0]["val_accuracy"] <= 1
    assert lines[-1]["event"] == "done" and lines[-1]["model"] == str(split / "model.safetensors")
    # the best checkpoint is the epoch of the best validation accuracy
    best = max(hb, key=lambda r: r["val_accuracy"])
    assert load_model(split / "model.safetensors").metadata["training"]["epoch"] == best["epoch"]


def test_folds_hold_out_a_test_part(tiny_dataset, tmp_path):
    train_shapes, val, test = select_shapes(config(tiny_dataset, tmp_path, folds=3, fold=1))
    assert len(test) in (1, 2) and len(train_shapes) + len(test) + len(val) == 4
    assert not {str(s.mesh_path) for s in test} & {str(s.mesh_path) for s in train_shapes}
    tests = [str(s.mesh_path) for i in range(3)
             for s in select_shapes(config(tiny_dataset, tmp_path, folds=3, fold=i))[2]]
    assert len(tests) == len(set(tests)) == 4


def test_init_seed_makes_an_ensemble_member_of_the_same_split(tiny_dataset, tmp_path):
    runs = {}
    for name, init_seed in (("plain", None), ("same", 0), ("other", 1)):
        train(config(tiny_dataset, tmp_path / name, epochs=1, folds=2, fold=0, val_fraction=0.3, init_seed=init_seed))
        runs[name] = load_model(tmp_path / name / "model.safetensors")
    split = lambda m: {k: m.metadata["training"][k] for k in ("train_shapes", "val_shapes", "test_shapes")}  # noqa: E731
    assert split(runs["other"]) == split(runs["plain"]) and runs["other"].metadata["training"]["init_seed"] == 1
    weights = {name: load_file(str(tmp_path / name / "model.safetensors")) for name in runs}
    # --init-seed equal to --seed is the plain run, bit for bit; another init seed trains other weights
    assert all(torch.equal(weights["same"][k], weights["plain"][k]) for k in weights["plain"])
    assert not torch.equal(weights["other"]["out.weight"], weights["plain"]["out.weight"])
    assert runs["same"].metadata["training"]["init_seed"] is None
    net, meta = combine_models([runs["plain"], runs["other"]])
    assert len(meta["ensemble"]) == 2 and net.architecture()["members"] == 2


def test_cli_reports_user_errors_in_one_line(tiny_dataset, tmp_path, capsys):
    assert cli.main(["train", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nowhere" in err and "no such folder" in err
    assert cli.main(["train", str(tiny_dataset), "--out", str(tmp_path / "o"), "--categories", "Teapot"]) == 2
    assert "no category Teapot" in capsys.readouterr().err
    assert cli.main(["train", str(tiny_dataset), "--out", str(tmp_path / "o"), "--folds", "3", "--fold", "3"]) == 2
    assert "--fold must be in 0..2" in capsys.readouterr().err


def test_two_process_ddp_run_yields_a_loadable_model(tiny_dataset, tmp_path):
    out = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "sfcn_core.cli", "train", str(tiny_dataset), "--out", str(out), "--epochs", "2",
           "--width", "0.125", "--work-faces", "800", "--threads", "1", "--progress", "jsonl",
           "--val-fraction", "0", "--augment", "1"]
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    # only rank 0 reports: 4 shapes over 2 ranks = 2 steps per epoch
    steps = [r for r in lines if r["event"] == "step"]
    assert [r["step"] for r in steps] == [1, 2, 3, 4]
    assert [r["epoch"] for r in lines if r["event"] == "epoch"] == [1, 2]
    assert lines[-1]["event"] == "done"
    model = load_model(out / "model.safetensors")
    assert model.metadata["training"]["world_size"] == 2
    assert model.metadata["training"]["prepare_version"] == PREPARE_VERSION
    assert sorted(model.categories) == ["Glasses", "Octopus", "Plier"]
    assert sorted(model.metadata["training"]["train_shapes"]) == \
        ["Glasses/52.off", "Glasses/58.off", "Octopus/125.off", "Plier/214.off"]
    # the category index gathers the shapes of both ranks
    assert sorted(model.metadata["category_index"]["categories"]) == ["Glasses", "Glasses", "Octopus", "Plier"]
    # the same kind of model as one process gives
    single = tmp_path / "single"
    train(config(tiny_dataset, single, epochs=1))
    one = load_model(single / "model.safetensors")
    assert one.metadata["architecture"] == model.metadata["architecture"]
    assert one.label_names == model.label_names
    assert {k: tuple(v.shape) for k, v in one.net.state_dict().items()} == \
        {k: tuple(v.shape) for k, v in model.net.state_dict().items()}


def _ddp_command(dataset, out, epochs: int) -> list[str]:
    return ["-m", "sfcn_core.cli", "train", str(dataset), "--out", str(out), "--epochs", str(epochs),
            "--width", "0.125", "--work-faces", "800", "--threads", "1", "--progress", "jsonl",
            "--val-fraction", "0", "--augment", "1"]


def test_a_rank_that_fails_ends_the_distributed_run_with_its_error(tiny_dataset, tmp_path):
    """Rank 1's shard (shape i goes to rank i % 2) holds Plier/214, whose label file names a face the mesh
    does not have: rank 1 fails preparing it, and the job ends at once with its one-line error, rank 0's
    own error naming itself, and no model."""
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    labels = data / "Plier" / "214_labels.txt"
    lines = labels.read_text().splitlines()
    lines[1] += " 999999"
    labels.write_text("\n".join(lines) + "\n")
    out = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT), SFCN_DIST_TIMEOUT="30")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           *_ddp_command(data, out, 2)]
    started = time.perf_counter()
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    seconds = time.perf_counter() - started
    assert run.returncode != 0
    errors = [line for line in run.stderr.splitlines() if line.startswith("sfcn: error: ")]
    assert f"sfcn: error: {labels}: refers to face 999999, but the mesh has 7604 faces " \
           "(face indices count from 1)" in errors, run.stderr[-3000:]
    # rank 0 saw the connection close (torchrun may stop it first, so its line is not always there)
    assert all(e == f"sfcn: error: {labels}: refers to face 999999, but the mesh has 7604 faces (face indices "
               "count from 1)" or e.startswith("sfcn: error: rank 0 of 2: another process failed") for e in errors)
    assert not (out / "model.safetensors").exists() and not (out / "state.json").exists()
    assert seconds < 100  # not a hang: gloo and torchrun end the job well before the 30 s timeout matters


def test_a_rank_that_stops_answering_ends_the_run_within_the_timeout(tiny_dataset, tmp_path):
    """Two ranks started by hand (no torchrun agent to stop the others); once they train, rank 1 is frozen
    (SIGSTOP, as a swapped-out or hung process): rank 0 gives up at its next collective after
    SFCN_DIST_TIMEOUT seconds with a one-line error naming itself, and exits 2."""
    import signal
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    timeout = 8
    base = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT), SFCN_DIST_TIMEOUT=str(timeout),
                MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE="2")
    ranks = [subprocess.Popen([sys.executable, *_ddp_command(tiny_dataset, tmp_path / "run", 200)], cwd=ROOT,
                              env=dict(base, RANK=str(r), LOCAL_RANK=str(r)), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for r in (0, 1)]
    try:
        for line in ranks[0].stdout:  # only rank 0 reports
            if json.loads(line)["event"] == "step":
                break
        else:
            pytest.fail(f"rank 0 ended before training: {ranks[0].stderr.read()[-2000:]}")
        os.kill(ranks[1].pid, signal.SIGSTOP)
        stopped = time.perf_counter()
        rest, err = ranks[0].communicate(timeout=timeout + 60)
        seconds = time.perf_counter() - stopped
    finally:
        for p in ranks:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
            p.communicate()
    assert ranks[0].returncode == 2, err[-3000:]
    assert re.fullmatch(f"sfcn: error: rank 0 of 2: another process failed or did not answer within {timeout} s "
                        rf"\(SFCN_DIST_TIMEOUT\): Timed out waiting {timeout * 1000}ms for (send|recv) operation "
                        "to complete", err.strip().splitlines()[-1]), err[-3000:]
    assert json.loads(rest.splitlines()[-1])["event"] == "error"
    assert timeout - 1 < seconds < timeout + 30


def test_cosine_schedule_starts_at_lr_and_decays_to_two_percent(tmp_path):
    from sfcn_core.train_config import TrainConfig, epoch_lr

    cosine = TrainConfig(dataset="d", out=str(tmp_path), epochs=10, lr_schedule="cosine")
    rates = [epoch_lr(cosine, e) for e in range(10)]
    assert rates[0] == pytest.approx(1e-3)
    assert all(a > b for a, b in zip(rates, rates[1:]))
    assert rates[-1] == pytest.approx(1e-3 * (0.02 + 0.98 * 0.5 * (1 + np.cos(np.pi * 0.9))))
    constant = TrainConfig(dataset="d", out=str(tmp_path), epochs=10)
    assert {epoch_lr(constant, e) for e in range(10)} == {1e-3}


def test_a_joint_model_names_the_category_of_its_training_shapes(tiny_dataset, tmp_path):
    """The category index in the metadata (sfcn_core.category) gives each training shape its own category:
    its nearest training descriptor is itself."""
    from sfcn_core.category import classify, shape_descriptor

    out = tmp_path / "joint"
    train(config(tiny_dataset, out, epochs=1, width=0.125, categories=["Octopus", "Glasses"], work_faces=1000,
                 val_fraction=0.0))
    model = load_model(out / "model.safetensors")
    index = model.metadata["category_index"]
    assert sorted(index["categories"]) == ["Glasses", "Glasses", "Octopus"]
    shapes, _, _ = select_shapes(config(tiny_dataset, out, categories=["Octopus", "Glasses"]))
    for shape in shapes:
        prepared = prepare_mesh(load_mesh(shape.mesh_path), PrepSettings.from_dict(model.metadata["prep_settings"]))
        scores = classify(index, shape_descriptor(prepared.features, prepared.work_mesh.face_areas))
        assert max(scores, key=scores.get) == shape.category
        assert sum(scores.values()) == pytest.approx(1.0)


def test_weight_decay_and_dropout_reach_the_run_and_its_metadata(tiny_dataset, tmp_path):
    plain, decayed = tmp_path / "plain", tmp_path / "decayed"
    train(config(tiny_dataset, plain, epochs=2))
    train(config(tiny_dataset, decayed, epochs=2, weight_decay=0.5, dropout=0.6))
    a, b = load_model(plain / "last.safetensors"), load_model(decayed / "last.safetensors")
    assert a.metadata["training"]["optimizer"]["name"] == "Adam"
    assert b.metadata["training"]["optimizer"] == {**a.metadata["training"]["optimizer"], "name": "AdamW",
                                                   "weight_decay": 0.5}
    assert a.net.dropout_p == 0.4 and b.net.dropout_p == 0.6 and b.metadata["architecture"]["dropout"] == 0.6
    # the same seed and steps: decoupled decay pulls every weight matrix towards 0
    norm = lambda m: sum(float(p.detach().float().square().sum())  # noqa: E731
                         for n, p in m.net.named_parameters() if n.endswith("weight"))
    assert norm(b) < 0.995 * norm(a)
    # a run saved before these settings existed resumes with their defaults, and only with those
    state_path = plain / "state.json"
    state = json.loads(state_path.read_text())
    for key in ("weight_decay", "dropout"):
        del state["settings"][key]
    state_path.write_text(json.dumps(state))
    with pytest.raises(TrainError, match="weight_decay: 0.0 then, 0.1 now"):
        train(config(tiny_dataset, plain, epochs=3, resume=True, weight_decay=0.1))
    train(config(tiny_dataset, plain, epochs=3, resume=True))
    assert json.loads(state_path.read_text())["epoch"] == 3


@pytest.mark.parametrize("bad, message", [({"weight_decay": -1.0}, "weight_decay must be >= 0"),
                                          ({"dropout": 1.0}, r"dropout must be in \[0, 1\)")])
def test_bad_regularisation_settings_are_refused(tiny_dataset, tmp_path, bad, message):
    with pytest.raises(TrainError, match=message):
        train(config(tiny_dataset, tmp_path, **bad))


# -- per-category heads (sfcn finetune) ------------------------------------------------------------
def test_finetune_trains_each_category_head_on_its_training_shapes(tiny_dataset, tmp_path):
    from sfcn_core.finetune import FinetuneConfig, finetune
    from sfcn_core.pipeline import segment

    run = tmp_path / "run"
    train(config(tiny_dataset, run, epochs=3, width=0.25, folds=2, fold=0, work_faces=1000))
    joint_path = run / "model.safetensors"
    joint_bytes = joint_path.read_bytes()
    joint = load_model(joint_path)
    out = tmp_path / "heads.safetensors"
    report = finetune(FinetuneConfig(model=str(joint_path), out=str(out), epochs=15, lr=3e-3, progress="none",
                                     threads=1))
    assert joint_path.read_bytes() == joint_bytes  # the input is never written
    tuned = load_model(out)
    training = joint.metadata["training"]
    trained = training["train_shapes"] + training["val_shapes"]
    # a category whose shapes are all held out keeps the shared layers
    assert tuned.net.head_categories == sorted({s.split("/")[0] for s in trained}) != sorted(joint.categories)
    assert tuned.metadata["finetune"]["epochs"] == 15 and tuned.metadata["weights_dtype"] == "float32"
    # each head trained on its category's training shapes only: the fold's, not the held-out ones
    per_category = report["members"][0]
    for category, row in per_category.items():
        assert row["shapes"] == sum(s.startswith(category + "/") for s in trained)
        assert row["held_out"] == sum(s.startswith(category + "/") for s in training["test_shapes"])
    # three epochs leave the joint model far from fitting; the heads alone fit their shapes better
    assert report["summary"]["train_after"] > report["summary"]["train_before"] + 0.02, report["summary"]
    shapes, val, test = select_shapes(config(tiny_dataset, run, folds=2, fold=0))
    shape = (shapes + val)[0]
    mesh = load_mesh(shape.mesh_path)
    prepared = prepare_mesh(mesh, PrepSettings.from_dict(tuned.metadata["prep_settings"]))
    shared = mesh_logits(tuned.net, prepared.features, prepared.pyramid)
    np.testing.assert_array_equal(shared, mesh_logits(joint.net, prepared.features, prepared.pyramid))
    own = mesh_logits(tuned.net, prepared.features, prepared.pyramid, category=shape.category)
    assert not np.allclose(own, shared)
    # inference runs the category's head, whether the category is given or chosen automatically
    ids = tuned.category_label_ids(shape.category)
    for given in (shape.category, None):
        seg = segment(mesh, [tuned], category=given, graphcut=False)
        assert seg.category == shape.category
        z = own[:, ids].astype(np.float64)
        expected = np.exp(z - z.max(1, keepdims=True))
        expected /= expected.sum(1, keepdims=True)
        np.testing.assert_allclose(seg.probabilities, expected[prepared.to_work], rtol=1e-5, atol=1e-6)


def test_finetune_refuses_what_it_cannot_do_in_one_line(tiny_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    train(config(tiny_dataset, run, epochs=1, categories=["Octopus", "Glasses"]))
    model = str(run / "model.safetensors")
    out = str(tmp_path / "h.safetensors")
    assert cli.main(["finetune", model, "-o", out, "--categories", "Teapot"]) == 2
    assert "no category Teapot" in capsys.readouterr().err
    assert cli.main(["finetune", model, "-o", model]) == 2
    assert "another file" in capsys.readouterr().err
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(tiny_dataset / "Glasses", elsewhere / "Glasses")  # Octopus/125 is not there
    assert cli.main(["finetune", model, "-o", out, "--dataset", str(elsewhere)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Octopus/125.off" in err and str(elsewhere) in err
    assert cli.main(["finetune", str(tmp_path / "missing.safetensors"), "-o", out]) == 2
    assert "missing.safetensors" in capsys.readouterr().err
    assert not Path(out).exists()


def test_finetune_gives_every_member_of_an_ensemble_its_own_heads(tiny_dataset, tmp_path):
    from sfcn_core.finetune import FinetuneConfig, finetune
    from sfcn_core.models import save_model

    members = []
    for seed in (0, 1):
        train(config(tiny_dataset, tmp_path / f"m{seed}", epochs=2, init_seed=seed, categories=["Glasses", "Plier"]))
        members.append(load_model(tmp_path / f"m{seed}" / "model.safetensors"))
    net, meta = combine_models(members)
    save_model(tmp_path / "ens.safetensors", net, meta, half=True)
    report = finetune(FinetuneConfig(model=str(tmp_path / "ens.safetensors"), out=str(tmp_path / "heads.safetensors"),
                                     epochs=3, progress="none"))
    tuned = load_model(tmp_path / "heads.safetensors")
    assert tuned.metadata["architecture"]["members"] == 2 and tuned.metadata["weights_dtype"] == "float16"
    assert len(report["members"]) == 2 and all(set(r) == {"Glasses", "Plier"} for r in report["members"])
    for k, member in enumerate(tuned.net.members):
        assert member.head_categories == ["Glasses", "Plier"]
        head = member.head("Plier")
        # each member's head moved away from the shared layers it started as
        assert not torch.equal(head.out.weight, member.out.weight)
        assert torch.equal(member.out.weight, members[k].net.out.weight.half().float())
