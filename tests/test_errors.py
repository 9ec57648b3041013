"""One error model (`sfcn_core.errors`): every error a user can cause is an `SFCNError`, `sfcn` prints it
on one line with status 2, the viewer's jobs pass its message on unchanged, and a model file whose metadata
is wrong in any field is refused when it is loaded (a fuzz test over every field), never later."""
from __future__ import annotations

import importlib
import json
import os
import pkgutil
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.torch import load_file, save

import sfcn_core
from sfcn_core import errors, models
from sfcn_core.errors import Cancelled, SFCNError
from sfcn_core.model import SFCN, SFCNEnsemble
from sfcn_core.read_mesh import load_mesh

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "resources" / "samples"
BUNDLED = ROOT / "resources" / "models" / "psb19.safetensors"


def sfcn(*args, timeout=300):
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    return subprocess.run([sys.executable, "-m", "sfcn_core.cli", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout, check=False)


def write_off(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    lines = ["OFF", f"{len(vertices)} {len(faces)} 0"]
    lines += [" ".join(f"{c:.9g}" for c in v) for v in vertices]
    lines += ["3 " + " ".join(map(str, f)) for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


# -- the classes ---------------------------------------------------------------------------------------
def test_every_error_class_of_the_library_is_an_sfcn_error():
    """Found by walking the package, so a module that is split or added is checked too."""
    found = {}
    for info in pkgutil.iter_modules(sfcn_core.__path__):
        module = importlib.import_module(f"sfcn_core.{info.name}")
        for value in vars(module).values():
            if isinstance(value, type) and issubclass(value, Exception) and value.__module__ == module.__name__:
                found[f"{module.__name__}.{value.__name__}"] = value
    from app.compute import ComputeError

    found["app.compute.ComputeError"] = ComputeError
    errors_found = {n: c for n, c in found.items() if not issubclass(c, Warning) and c not in (SFCNError, Cancelled)}
    for name in ("sfcn_core.models.ModelError", "sfcn_core.labels.LabelError", "sfcn_core.graphcut.GraphCutError",
                 "sfcn_core.datasets.DatasetError", "sfcn_core.cli.UserError"):
        assert name in errors_found
    assert [n for n, c in errors_found.items() if not issubclass(c, SFCNError)] == []
    # the library's own kept ValueError as a second base: an ``except ValueError`` still catches them; a
    # missing PyTorch is an ImportError instead, what an ``except ImportError`` around an optional import expects
    assert issubclass(errors.NeedsTorch, ImportError)
    assert [n for n, c in errors_found.items() if n.startswith("sfcn_core.")
            and n not in ("sfcn_core.cli.UserError", "sfcn_core.errors.NeedsTorch")
            and not issubclass(c, ValueError)] == []


def test_one_cancelled():
    from app import compute
    from sfcn_core import evaluate, pipeline, prepare

    assert prepare.Cancelled is pipeline.Cancelled is evaluate.Cancelled is compute.Cancelled is errors.Cancelled
    assert not issubclass(Cancelled, SFCNError)  # not an error: the user asked for it


# -- the command line ----------------------------------------------------------------------------------
def _one_error_line(done) -> str:
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sfcn: error: "), done.stderr
    return lines[0]


@pytest.mark.parametrize("collapse", ["point", "line"])
def test_segment_of_a_mesh_without_area_is_one_line_and_status_2(tmp_path, collapse):
    """A real sample with all its vertices moved to one point, or onto one line: every face has zero area
    (it used to end in a GraphCutError traceback, or run out of memory on the point)."""
    mesh = load_mesh(SAMPLES / "airplane_74.off")
    vertices = np.zeros_like(mesh.vertices) if collapse == "point" else mesh.vertices * [1.0, 0.0, 0.0]
    path = write_off(tmp_path / f"{collapse}.off", vertices, mesh.faces)
    out = tmp_path / "out.ply"
    line = _one_error_line(sfcn("segment", path, "-o", out))
    assert line == (f"sfcn: error: {path}: every triangle has zero area (the vertices lie on a line or at one "
                    "point); there is no surface to segment")
    assert not out.exists()


@pytest.mark.parametrize("case", ["one triangle", "two disjoint triangles", "flat sample"])
def test_segment_of_odd_meshes_labels_every_face(tmp_path, case):
    if case == "one triangle":
        vertices, faces = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])
    elif case == "two disjoint triangles":
        vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [6, 5, 5], [5, 6, 5]])
        faces = np.array([[0, 1, 2], [3, 4, 5]])
    else:  # the airplane pressed flat onto a plane: no depth, but area
        mesh = load_mesh(SAMPLES / "airplane_74.off")
        vertices, faces = mesh.vertices * [1.0, 1.0, 0.0], mesh.faces
    path = write_off(tmp_path / "odd.off", vertices, faces)
    out = tmp_path / "out.ply"
    done = sfcn("segment", path, "-o", out, "--json")
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    report = json.loads(done.stdout)
    assert report["faces"] == len(faces) and sum(report["labels"].values()) == len(faces)
    from sfcn_core.labels import read_labels

    labels = read_labels(out, load_mesh(out))
    assert labels.labels.shape == (len(faces),) and (labels.labels >= 0).all()


def test_segment_with_a_model_of_bad_metadata_is_one_line(tmp_path):
    bad = tmp_path / "bad.safetensors"
    tensors, meta = _tiny_file_contents()
    bad.write_bytes(save(tensors, metadata=models.encode_metadata({**meta, "graphcut": [1]})))
    line = _one_error_line(sfcn("segment", SAMPLES / "octopus_125.off", "--model", bad, "-o", tmp_path / "o.ply"))
    assert line.startswith(f"sfcn: error: {bad}: graphcut must be a JSON object")


# -- model files -----------------------------------------------------------------------------------------
def _tiny_model():
    """A tiny network (width 1/16, two members with heads) that reads the bundled model's input and labels,
    so that the bundled model's metadata, every field of it, fits it; and that metadata."""
    _, bundled = models.read_header(BUNDLED)
    arch = bundled["architecture"]
    torch.manual_seed(0)
    members = []
    for k in range(2):
        net = SFCN(arch["in_channels"], arch["n_labels"], arch["n_neighbours"], width=0.0625,
                   head_categories=arch["head_categories"])
        net.set_standardisation(np.asarray(bundled["ensemble"][k]["input_mean"]),
                                np.asarray(bundled["ensemble"][k]["input_std"]))
        members.append(net)
    return SFCNEnsemble(members).eval(), bundled


_CONTENTS = {}


def _tiny_file_contents() -> tuple[dict, dict]:
    """(tensors, metadata) of the tiny model saved by `save_model` (so the metadata is checked once)."""
    if not _CONTENTS:
        import tempfile

        net, meta = _tiny_model()
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "tiny.safetensors"
            models.save_model(path, net, meta, half=True)
            _CONTENTS["tensors"] = load_file(str(path))
            _CONTENTS["meta"] = models.read_header(path)[1]
    return _CONTENTS["tensors"], json.loads(json.dumps(_CONTENTS["meta"]))


@pytest.mark.parametrize("field, value, message", [
    ("graphcut", [1], "graphcut must be a JSON object"),
    ("inference", "x", "inference must be a JSON object"),
])
def test_bad_settings_are_refused_at_load_naming_file_and_field(tmp_path, field, value, message):
    tensors, meta = _tiny_file_contents()
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(save(tensors, metadata=models.encode_metadata({**meta, field: value})))
    with pytest.raises(models.ModelError, match=f"^{re.escape(str(bad))}: {message}"):
        models.load_model(bad)


def _raw_file(path: Path, header: bytes, body: bytes = b"") -> Path:
    path.write_bytes(struct.pack("<Q", len(header)) + header + body)
    return path


def test_hostile_headers_are_refused_by_safetensors_with_the_file_named(tmp_path):
    cases = {
        "huge length": (struct.pack("<Q", 2**63) + b"{}", "not a safetensors model file"),
        "length past the end": (struct.pack("<Q", 4096) + b"{}", "truncated model file, or not a safetensors one"),
        "trailing bytes": (None, "truncated model file, or not a safetensors one"),
        "data past the end": (None, "truncated model file, or not a safetensors one"),
        "offsets not the shape": (None, "not a safetensors model file"),
        "metadata not str": (None, r"not a safetensors model file \(header is not JSON of the safetensors layout"),
        "nested too deep": (None, "metadata 'deep' is not valid JSON"),
    }
    tensors, meta = _tiny_file_contents()
    good = save(tensors, metadata=models.encode_metadata(meta))
    for name, (data, message) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.safetensors"
        if name == "trailing bytes":
            path.write_bytes(good + b"\0" * 16)
        elif name == "data past the end":
            _raw_file(path, b'{"w":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}}', b"\0" * 8)
        elif name == "offsets not the shape":  # 4 float32 are 16 bytes, not 8
            _raw_file(path, b'{"w":{"dtype":"F32","shape":[4],"data_offsets":[0,8]}}', b"\0" * 8)
        elif name == "metadata not str":
            _raw_file(path, b'{"__metadata__":{"format":1}}')
        elif name == "nested too deep":  # valid JSON in a string, deeper than Python's recursion limit
            deep = json.dumps("[" * 100_000 + "]" * 100_000)
            _raw_file(path, ('{"__metadata__":{"deep":' + deep + "}}").encode())
        else:
            path.write_bytes(data)
        with pytest.raises(models.ModelError, match=f"^{re.escape(str(path))}: {message}"):
            models.load_model(path)


def _json_values():
    leaves = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
    return st.recursive(leaves, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6),
                                                                                           inner, max_size=4),
                        max_leaves=8)


# the fields of ``training`` that code reads (eval, finetune, resuming); the others are a record
READ_TRAINING = ("dataset", "train_shapes", "val_shapes", "test_shapes", "epoch", "augment", "levels", "n_neighbours",
                 "work_faces", "extra_features")


def _field_paths(meta: dict) -> list[tuple]:
    """Every top-level field, every field of a JSON object in it and one level further (of ``categories``
    one category, which stands for all; of ``training`` those code reads), and the optional settings the
    bundled model does not have."""
    paths = [("graphcut", "by_category"), ("categories", min(meta["categories"]))]
    for key, value in meta.items():
        paths.append((key,))
        if isinstance(value, dict) and key != "categories":
            for sub, inner in value.items():
                if key == "training" and sub not in READ_TRAINING:
                    continue
                paths.append((key, sub))
                if isinstance(inner, dict):
                    paths += [(key, sub, k) for k in inner]
    return sorted(set(paths))


_, _BUNDLED_META = models.read_header(BUNDLED)
FIELDS = _field_paths(_BUNDLED_META)


@pytest.fixture(scope="module")
def fuzz_mesh():
    return load_mesh(SAMPLES / "octopus_125.off")  # 2,682 triangles: used as it is (no simplification)


@pytest.mark.parametrize("path", FIELDS, ids=[".".join(p) for p in FIELDS])
@settings(max_examples=3, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(value=_json_values())
def test_fuzz_model_metadata_is_refused_at_load_or_works(tmp_path, fuzz_mesh, path, value):
    """Each field (or field of a field) replaced with a random JSON value: either load_model refuses the
    file with a ModelError naming it, or the model loads and segments a real mesh (no other exception)."""
    from sfcn_core.pipeline import segment

    tensors, meta = _tiny_file_contents()
    target = meta
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    file = tmp_path / "fuzz.safetensors"
    file.write_bytes(save(tensors, metadata=models.encode_metadata(meta)))
    try:
        loaded = models.load_model(file)
    except models.ModelError as exc:
        assert str(exc).startswith(f"{file}: ") and "\n" not in str(exc)
        return
    seg = segment(fuzz_mesh, loaded)
    assert seg.labels.shape == (fuzz_mesh.n_faces,)
    assert seg.labels.min() >= 0 and seg.labels.max() < len(seg.label_names)


# -- the viewer's jobs -------------------------------------------------------------------------------------
def _job_outcome(qtbot, fn):
    from app.workers import Job

    job = Job("test", fn)
    with qtbot.waitSignal(job.done, timeout=10_000):
        job.start()
    return job


def test_jobs_report_sfcn_errors_as_they_are_and_bugs_with_their_type(qtbot):
    def user_error(progress, cancel):
        raise models.ModelError("/some/model.safetensors: graphcut must be a JSON object")

    def bug(progress, cancel):
        return {}["missing"]

    def cancelled(progress, cancel):
        raise Cancelled("cancelled")

    job = _job_outcome(qtbot, user_error)
    assert job.outcome == "failed" and job.error == "/some/model.safetensors: graphcut must be a JSON object"
    job = _job_outcome(qtbot, bug)
    assert job.outcome == "failed" and job.error == "KeyError: 'missing'"
    job = _job_outcome(qtbot, cancelled)
    assert job.outcome == "cancelled" and job.error is None


def test_model_metadata_with_a_control_character_in_a_key_gives_a_one_line_error(tmp_path):
    """The case the fuzz test above found: an unknown preparation setting whose name holds a newline is
    named in the message, escaped, so the message stays one line."""
    tensors, meta = _tiny_file_contents()
    meta["prep_settings"] = {**meta["prep_settings"], "evil\nkey": 1}
    file = tmp_path / "evil.safetensors"
    file.write_bytes(save(tensors, metadata=models.encode_metadata(meta)))
    with pytest.raises(models.ModelError) as caught:
        models.load_model(file)
    message = str(caught.value)
    assert message.startswith(f"{file}: ") and "\n" not in message and "'evil\\nkey'" in message
