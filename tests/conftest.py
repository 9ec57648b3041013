"""Shared test fixtures: real data paths, an isolated cache, temporary files kept in the repository."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from sfcn_core.resources import resource_path

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = resource_path("samples")
SHARED_DATA = ROOT.parent / "shared" / "data"
PSB = SHARED_DATA / "psb"
COSEG = SHARED_DATA / "coseg"


# What the tests and the programs they start write to a temporary folder (pytest's tmp_path, tempfile) lands
# in the repository's .tmp/ (as with `make test`), never in the system's; and Mesa's and Qt's caches in .cache/.
# Set here, at import, because pytest chooses its tmp_path root later, on first use.
if "TMPDIR" not in os.environ:
    (ROOT / ".tmp").mkdir(exist_ok=True)
    os.environ["TMPDIR"] = str(ROOT / ".tmp")
    tempfile.tempdir = None  # forget a folder chosen before this point
os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".cache"))


def pytest_sessionstart(session):
    """Stop at once, with one clear line, when the development data is not beside the repository: many
    tests read it (some directly by path), and without it the run fails in confusing ways, or worse."""
    if not PSB.is_dir() or not (SHARED_DATA / "psb_human_seg").is_dir():
        pytest.exit(f"development data not found at {SHARED_DATA}: the tests need ../shared/data "
                    "(CI and developers have it beside the repository)", returncode=2)


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Tests never read or write the user's cache."""
    old = os.environ.get("SFCN_CACHE_DIR")
    os.environ["SFCN_CACHE_DIR"] = str(tmp_path_factory.mktemp("sfcn_cache"))
    yield
    if old is None:
        os.environ.pop("SFCN_CACHE_DIR", None)
    else:
        os.environ["SFCN_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def psb_root() -> Path:
    if not PSB.is_dir():
        pytest.fail(f"development data not found at {PSB}: CI and developers have ../shared/data")
    return PSB


@pytest.fixture(scope="session")
def coseg_root() -> Path:
    if not COSEG.is_dir():
        pytest.fail(f"development data not found at {COSEG}: CI and developers have ../shared/data")
    return COSEG


@pytest.fixture(scope="session")
def sample_mesh_path() -> Path:
    return SAMPLES / "human_9.off"


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test, then as many as before (the network and training tests run
    their small networks on one thread, as `_tiny_model` trains on one)."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
