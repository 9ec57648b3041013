"""The disk cache shared by the command line, training and the viewer.

Entries are .npz files keyed by a caller-made key (mesh content hash + settings). Writes are atomic; an
entry that cannot be read back is deleted and reported as missing, so it is recomputed, never trusted.
The folder is ``$SFCN_CACHE_DIR``, else ``$XDG_CACHE_HOME/sfcn``, else ``~/.cache/sfcn``.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from .atomic import atomic_write_bytes


def cache_dir() -> Path:
    if os.environ.get("SFCN_CACHE_DIR"):
        return Path(os.environ["SFCN_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sfcn"


def make_key(*parts) -> str:
    """A short stable key from strings, numbers and JSON-able settings."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _entry(kind: str, key: str) -> Path:
    return cache_dir() / kind / f"{key}.npz"


def load(kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored under (kind, key), or None when absent or unreadable (then it is deleted)."""
    path = _entry(kind, key)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError):
        path.unlink(missing_ok=True)
        return None


def save(kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Store arrays under (kind, key), atomically. A cache that cannot be written is not an error."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    try:
        atomic_write_bytes(_entry(kind, key), buf.getvalue())
    except OSError:
        pass
