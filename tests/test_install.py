"""`pip install .`, not editable: the wheel holds every module and the bundled data, and the installed `sfcn`
segments a sample from another folder with the model inside the installed package, not the checkout's.

The throwaway venv reuses this venv's installed dependencies (a .pth line naming its site-packages) so that
nothing is downloaded; the wheel goes in with --no-deps."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import sfcn_core
from sfcn_core import pipeline
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path

ROOT = Path(__file__).resolve().parents[1]
# what a copy of the checkout leaves out: state of this checkout, not source
NOT_SOURCE = shutil.ignore_patterns(".git", ".venv", ".tmp", ".cache", "build", "dist", "out", "runs", "*.egg-info",
                                    "__pycache__", ".pytest_cache", ".hypothesis", ".*.part")
SAMPLE = "octopus_125.off"


def _run(cmd, **kwargs):
    done = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=300, **kwargs)
    assert done.returncode == 0, f"{cmd}\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the checkout: setuptools' build/ folder in the checkout would still
    hold modules deleted since an earlier build."""
    base = tmp_path_factory.mktemp("wheel")
    shutil.copytree(ROOT, base / "src", ignore=NOT_SOURCE)
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", base / "dist",
          base / "src"])
    (built,) = (base / "dist").glob("sfcn_viewer-*.whl")
    return built


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed, then this venv's dependencies made visible."""
    env = tmp_path_factory.mktemp("venv") / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", env])
    python = env / "bin" / "python"
    # installed before the .pth line exists, so pip sees no other sfcn-viewer (this venv's editable one)
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps", "--no-index", wheel])
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    # plain path lines: the .pth files in those folders (an editable install's among them) are not run, so
    # the checkout stays unseen
    ours = [p for p in sys.path if Path(p).name in ("site-packages", "dist-packages")]
    (site / "_project_dependencies.pth").write_text("".join(f"{p}\n" for p in ours))
    return env


def _clean_env() -> dict:
    """The environment without what would put the checkout on the path."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSAFEPATH")}


def test_wheel_holds_every_module_and_the_bundled_data(wheel):
    expected = {p.relative_to(ROOT).as_posix() for pkg in ("sfcn_core", "app") for p in (ROOT / pkg).rglob("*.py")
                if "__pycache__" not in p.parts}
    expected |= {"sfcn_core/resources/" + p.relative_to(ROOT / "resources").as_posix()
                 for p in (ROOT / "resources").rglob("*") if p.is_file() and "__pycache__" not in p.parts}
    with zipfile.ZipFile(wheel) as zf:
        names = {n for n in zf.namelist() if ".dist-info/" not in n}
        entry_points = zf.read(next(n for n in zf.namelist() if n.endswith(".dist-info/entry_points.txt"))).decode()
        metadata = zf.read(next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))).decode()
        licences = [n for n in zf.namelist() if n.endswith(".dist-info/licenses/LICENSE")]
    assert names == expected
    # the licence as an SPDX expression (setuptools stops building the older table form in 2027) and its text
    assert "License-Expression: MIT" in metadata.splitlines() and len(licences) == 1
    assert "sfcn = sfcn_core.cli:main" in entry_points and "sfcn-viewer = app.main:main" in entry_points


@pytest.fixture(scope="module")
def installed(venv, tmp_path_factory) -> dict:
    """Where the installed package, run from another folder, finds itself and its bundled data."""
    probe = ("import json, sfcn_core, app.window as w; from sfcn_core.models import bundled_model_paths; "
             "from sfcn_core.resources import resource_path; "
             "print(json.dumps({'package': sfcn_core.__file__, 'models': [str(p) for p in bundled_model_paths()], "
             f"'sample': str(resource_path('samples', {SAMPLE!r})), 'viewer_sample': str(w.SAMPLE), "
             "'icon': str(w.ICON)}))")
    found = _run([venv / "bin" / "python", "-c", probe], cwd=tmp_path_factory.mktemp("elsewhere"), env=_clean_env())
    return json.loads(found.stdout)


def test_installed_package_finds_its_bundled_data_inside_the_venv(venv, installed, tmp_path):
    site = (venv / "lib").resolve()
    paths = {k: Path(v).resolve() for k, v in installed.items() if k != "models"}
    models = [Path(p).resolve() for p in installed["models"]]
    assert [p.name for p in models] == sorted(p.name for p in resource_path("models").glob("*.safetensors")) != []
    for path in [*paths.values(), *models]:
        assert path.is_relative_to(site) and path.is_file(), path
    assert paths["viewer_sample"].name == "human_9.off" and paths["icon"].name == "sfcn.svg"
    viewer = _run([venv / "bin" / "sfcn-viewer", "--help"], cwd=tmp_path, env=_clean_env())
    assert viewer.stdout.startswith("usage: sfcn-viewer")
    # both commands say the version the package was installed as (pyproject's), which is sfcn_core's own
    installed_version = _run([venv / "bin" / "python", "-c", "import importlib.metadata as m; "
                              "print(m.version('sfcn-viewer'))"], cwd=tmp_path, env=_clean_env()).stdout.strip()
    assert installed_version == sfcn_core.__version__
    for command in ("sfcn", "sfcn-viewer"):
        said = _run([venv / "bin" / command, "--version"], cwd=tmp_path, env=_clean_env()).stdout.strip()
        assert said == f"{command} {installed_version}"


def test_installed_sfcn_segments_a_sample_from_another_folder(venv, installed, tmp_path):
    import trimesh

    env = dict(_clean_env(), VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    done = _run([venv / "bin" / "sfcn", "segment", installed["sample"], "-o", "out.ply", "--json"], cwd=tmp_path,
                env=env)
    report = json.loads(done.stdout)
    loaded = trimesh.load(str(tmp_path / "out.ply"), process=False)
    labels = np.asarray(loaded.metadata["_ply_raw"]["face"]["data"]["label"]).reshape(-1)
    # the same labels as the checkout's bundled model gives in this process
    seg = pipeline.segment(load_mesh(resource_path("samples", SAMPLE)), pipeline.load_models())
    assert report["faces"] == len(loaded.faces) == seg.refined.shape[0] == 2682
    assert report["category"] == seg.category
    np.testing.assert_array_equal(labels, seg.refined)
