"""How a labelling was made, in the lines a file written from it carries (`labels.write_labels`' ``made_by``:
PLY and OBJ header comments, a `.vtp` field array), so a labelled file says which release, model, category
and graph cut gave it."""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path


def model_identity(path) -> str:
    """"<file name> sha256:<first 12 hex digits of the file's SHA-256>" of a model file; "a model not read
    from a file" for None. The digest is remembered while the file is unchanged."""
    if path is None:
        return "a model not read from a file"
    path = Path(path)
    try:
        stat = path.stat()
        digest = _file_digest(str(path.resolve()), stat.st_mtime_ns, stat.st_size)
    except OSError:
        return f"{path.name} (the file can no longer be read)"
    return f"{path.name} sha256:{digest[:12]}"


@functools.lru_cache(maxsize=16)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def made_by(model: str, category: str, category_scores: dict[str, float] | None = None,
            category_confident: bool = True, smoothness: float | None = None, variants: int = 1) -> list[str]:
    """The lines for labels made by ``model`` (`model_identity`) for ``category``: the sfcn release, the
    model, the category (with the automatic choice's probability where ``category_scores`` held a choice
    between several), the graph cut's ``smoothness`` (None: the network's labels, no cut) and the number of
    preparations averaged where more than one."""
    from . import __version__

    scores = category_scores or {}
    lines = [f"sfcn {__version__}", f"model {model}"]
    lines.append(f"category {category}" + (
        f" (automatic: probability {scores.get(category, 0.0):.2f}{'' if category_confident else ', not confident'})"
        if len(scores) > 1 else ""))
    lines.append(f"graph cut smoothness {smoothness:g}" if smoothness is not None else "network labels, no graph cut")
    if variants > 1:
        lines.append(f"probabilities averaged over {variants} preparations")
    return lines
