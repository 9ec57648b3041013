"""The one error model of SFCN Viewer.

`SFCNError` is the base of everything a user can cause: a bad mesh, label file, model file, dataset or
setting. Each module raises its own subclass (`MeshError`, `LabelError`, `ModelError`, ...) so callers can
tell them apart, and every message is one line that starts with the file or setting at fault and says what
is wrong. The subclasses also derive from ValueError, as they did before this base existed, so an
``except ValueError`` around a library call still catches them. The command line prints such an error on one
line and exits 2 (`sfcn_core.cli.main`); the viewer shows its message as it is in a message box
(`app.workers.Job`), where anything else is shown with its type and its traceback goes to stderr: anything
else that escapes is a bug.

`NeedsTorch` is the error of a job that trains (`sfcn train`, `finetune`, `ensemble`, the viewer's Train
dialog) where PyTorch is not installed: segmenting, evaluating and viewing do not need it (the `train` extra
of the package brings it).

`Cancelled` is not an error: a long job (features, training, evaluation) raises it when the user asked it
to stop, from wherever the cancellation was checked.
"""
from __future__ import annotations

__all__ = ["SFCNError", "NeedsTorch", "Cancelled", "require_torch"]


class SFCNError(Exception):
    """Base of every error the user can cause; the message names the file or setting and the problem."""


class Cancelled(Exception):
    """The user stopped the job; nothing was written."""


class NeedsTorch(SFCNError, ImportError):
    """PyTorch is needed for this job and is not installed."""


def require_torch(job: str) -> None:
    """Raise `NeedsTorch` naming ``job`` (e.g. "sfcn train") where torch cannot be imported."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise NeedsTorch(f"{job} needs PyTorch, which is not installed in this environment: install it with "
                         "pip install 'sfcn-viewer[train]' (or pip install torch)") from None
