"""Shared test fixtures: real data paths, an isolated cache."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "resources" / "samples"
SHARED_DATA = ROOT.parent / "shared" / "data"
PSB = SHARED_DATA / "psb"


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
def sample_mesh_path() -> Path:
    return SAMPLES / "human_9.off"
