"""The numpy forward pass (`sfcn_core.forward`) against the torch module it stands in for at inference,
on the bundled models and real prepared meshes; and inference without torch in a process of its own."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sfcn_core import forward, pipeline
from sfcn_core.architecture import parameter_shapes
from sfcn_core.model import SFCN, SFCNEnsemble, mesh_logits
from sfcn_core.models import LoadedModel, bundled_model_paths, load_model
from sfcn_core.prepare import PrepSettings, prepare_mesh
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

SAMPLES = resource_path("samples")
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("arch, widths", [
    ({"in_channels": 95, "n_labels": 7, "n_neighbours": 8, "width": 0.25}, [0.25]),
    ({"in_channels": 101, "n_labels": 30, "n_neighbours": 6, "width": 0.5, "head_categories": ["A", "B"],
      "shared_labels": 25, "head_labels": {"B": [25, 26, 27]}}, [0.5, 0.25]),
])
def test_parameter_shapes_are_the_torch_modules_state_dict(arch, widths):
    nets = [SFCN(**{**arch, "width": w}) for w in widths]
    net = nets[0] if len(nets) == 1 else SFCNEnsemble(nets)
    assert parameter_shapes(arch, widths) == {k: tuple(v.shape) for k, v in net.state_dict().items()}


def test_parameter_shapes_refuse_what_the_module_refuses():
    bad = {"in_channels": 95, "n_labels": 7, "n_neighbours": 8, "width": 0.25, "head_categories": ["A", "A"]}
    with pytest.raises(ValueError, match="duplicates"):
        parameter_shapes(bad, [0.25])
    with pytest.raises(ValueError, match="duplicates"):
        SFCN(**bad)


@pytest.mark.parametrize("path", bundled_model_paths(), ids=lambda p: p.stem)
def test_the_numpy_forward_gives_the_torch_networks_logits_on_the_bundled_models(path):
    model = load_model(path)
    mesh = load_mesh(SAMPLES / "human_9.off")
    prepared = prepare_mesh(mesh, pipeline.prep_settings_for(model))
    features = pipeline.network_input(prepared, model)
    for category in [None, *model.head_categories[:2]]:
        expected = mesh_logits(model.net, features, prepared.pyramid, category=category)
        got = forward.mesh_logits(model.weights, model.architecture, features, prepared.pyramid, category=category)
        assert got.shape == expected.shape == (prepared.work_mesh.n_faces, len(model.label_names))
        assert got.dtype == np.float32
        np.testing.assert_allclose(got, expected, atol=1e-4, rtol=1e-4)
        assert (got.argmax(axis=1) == expected.argmax(axis=1)).mean() > 0.999


def test_the_numpy_forward_fills_a_new_categorys_own_columns():
    """A head with labels of its own (a category the model never saw) writes its columns only, the shared
    output layer the first ``shared_labels``, as the torch module does; random weights, so every layer
    counts."""
    torch.manual_seed(0)
    mesh = load_mesh(SAMPLES / "plier_214.off")
    prepared = prepare_mesh(mesh, PrepSettings(work_faces=1500))
    base = SFCN(prepared.features.shape[1], 5, prepared.pyramid.neighbours[0].shape[1], width=0.125)
    base.set_standardisation(prepared.features.mean(axis=0), prepared.features.std(axis=0))  # as training does
    net = base.with_heads(["Old", "New"], {"New": [5, 6, 7]})
    for p in net.heads[1].out.parameters():
        torch.nn.init.normal_(p)  # a fresh head's output layer starts at zero
    net.eval()
    arch = net.architecture()
    weights = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    for category in (None, "Old", "New"):
        expected = mesh_logits(net, prepared.features, prepared.pyramid, category=category)
        got = forward.mesh_logits(weights, arch, prepared.features, prepared.pyramid, category=category)
        np.testing.assert_allclose(got, expected, atol=1e-4, rtol=1e-4)
    new = forward.mesh_logits(weights, arch, prepared.features, prepared.pyramid, category="New")
    assert np.all(new[:, :5] == 0) and np.abs(new[:, 5:]).min(axis=0).max() > 0


def test_a_loaded_models_net_and_weights_are_one_memory():
    model = load_model(bundled_model_paths()[0])
    name = next(k for k in model.weights if k.endswith("out.bias"))
    net = model.net  # built from the weights on first use
    with torch.no_grad():
        net.state_dict()[name].add_(1.0)
    assert np.array_equal(model.weights[name], net.state_dict()[name].numpy())
    with pytest.raises(ValueError, match="one of the two"):
        LoadedModel(model.metadata)


def test_segmenting_from_the_command_line_never_imports_torch(tmp_path):
    out = tmp_path / "human_9.ply"
    code = ("import sys\n"
            "from sfcn_core.cli import main\n"
            f"rc = main(['segment', {str(SAMPLES / 'human_9.off')!r}, '-o', {str(out)!r}])\n"
            "print('torch' in sys.modules, rc)\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False 0"
    import trimesh

    assert len(trimesh.load(out, process=False).faces) == load_mesh(SAMPLES / "human_9.off").n_faces


def _sfcn_without_torch(args: list[str]) -> subprocess.CompletedProcess:
    """`sfcn ARGS` in a fresh process where `import torch` fails, as in an install without the train extra
    (a None entry in sys.modules is Python's own way to make an import raise ImportError)."""
    code = ("import sys\n"
            "sys.modules['torch'] = None\n"
            "from sfcn_core.cli import main\n"
            f"sys.exit(main({args!r}))\n")
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_without_torch_segmenting_works_and_training_says_what_to_install(tmp_path):
    out = tmp_path / "octopus.ply"
    done = _sfcn_without_torch(["segment", str(SAMPLES / "octopus_125.off"), "-o", str(out)])
    assert done.returncode == 0, done.stderr
    import trimesh

    labelled = trimesh.load(out, process=False)
    assert len(labelled.faces) == load_mesh(SAMPLES / "octopus_125.off").n_faces
    for args, job in ((["train", str(tmp_path), "--out", str(tmp_path / "run")], "sfcn train"),
                      (["finetune", str(bundled_model_paths()[0]), "--shapes", str(tmp_path), "-o",
                        str(tmp_path / "tuned.safetensors")], "sfcn finetune")):
        done = _sfcn_without_torch(args)
        assert done.returncode == 2
        assert done.stderr.strip() == (f"sfcn: error: {job} needs PyTorch, which is not installed in this "
                                       "environment: install it with pip install 'sfcn-viewer[train]' (or pip "
                                       "install torch)")
    assert not (tmp_path / "run").exists() and not (tmp_path / "tuned.safetensors").exists()


def test_a_bfloat16_model_file_loads_through_torch_and_says_so_without_it(tmp_path):
    """numpy has no bfloat16: such a file is read through torch, and where torch is missing the refusal
    names the file."""
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    source = bundled_model_paths()[0]
    with safe_open(str(source), framework="numpy") as f:
        metadata = f.metadata()
    path = tmp_path / "bf16.safetensors"
    save_file({k: v if k.endswith(("input_mean", "input_std")) else v.to(torch.bfloat16)
               for k, v in load_file(str(source)).items()}, str(path), metadata=metadata)
    model = load_model(path)
    name = next(k for k in model.weights if k.endswith("out.weight"))
    expected = load_file(str(path))[name].float().numpy()
    assert model.weights[name].dtype == np.float32 and np.array_equal(model.weights[name], expected)
    code = ("import sys\n"
            "sys.modules['torch'] = None\n"
            "from sfcn_core.models import load_model\n"
            "from sfcn_core.errors import NeedsTorch\n"
            "try:\n"
            f"    load_model({str(path)!r})\n"
            "except NeedsTorch as exc:\n"
            "    print(exc)\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.stdout.strip() == (f"{path}: reading its bfloat16 tensors needs PyTorch, which is not installed in "
                                   "this environment: install it with pip install 'sfcn-viewer[train]' (or pip "
                                   "install torch)"), done.stderr
