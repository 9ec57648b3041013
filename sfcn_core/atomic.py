"""Atomic file writes: a failed or interrupted write never leaves a half-written file behind."""
from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path`` in one rename,
    on any exception it is deleted and ``path`` is left as it was.

    The new file keeps the permission bits of the file it replaces (a read-only export stays read-only);
    a file that did not exist gets the usual 0o666 less the umask, not mkstemp's 0600.

    >>> with atomic_write("out.ply") as f:
    ...     f.write(data)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        permissions = stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        permissions = 0o666 & ~_umask()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):  # not on Windows before Python 3.13, whose files have no such bits to keep
            os.fchmod(fd, permissions)  # the open descriptor still writes when the bits say read-only
        # text in UTF-8 on every system (Windows' default is the locale's code page)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_write(path, "wb") as f:
        f.write(data)


def output_problem(path) -> str | None:
    """Why ``path`` cannot be written as a file, or None: it is a folder, a folder it would go in is a
    file, or its folder (the nearest one that exists; `atomic_write` makes the missing ones) is not
    writable. Cheap: for checking an output before long work."""
    path = Path(path)
    if path.is_dir():
        return "is a folder, not a file"
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        return f"cannot be written: {folder} is not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"cannot be written: no permission to write in {folder}"
    return None


def _umask() -> int:
    """The process's umask, read without changing it where the system tells it (Linux): setting it to read
    it would race with threads that create files meanwhile."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    umask = os.umask(0o022)
    os.umask(umask)
    return umask
