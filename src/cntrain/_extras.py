"""Optional dependencies: the core needs torch, numpy and tqdm only; the rest comes with an extra.

``pip install 'cntrain[tensorboard]'`` adds TensorBoard logging (``CollaborativeTrainer(log_dir=...)``),
``pip install 'cntrain[paper]'`` everything ``cntrain reproduce`` needs (the paper's tasks, baselines,
plots and the experiment command line).
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRA_OF", "MissingExtraError", "extra_for", "require_extra"]

# top-level module -> (pip package, extra that installs it)
EXTRA_OF: dict[str, tuple[str, str]] = {
    "tensorboard": ("tensorboard", "tensorboard"),
    "gymnasium": ("gymnasium", "paper"),
    "stable_baselines3": ("stable-baselines3", "paper"),
    "pytorch_kinematics": ("pytorch-kinematics", "paper"),
    "librosa": ("librosa", "paper"),
    "numba": ("numba", "paper"),
    "matplotlib": ("matplotlib", "paper"),
    "tyro": ("tyro", "paper"),
    "evotorch": ("evotorch", "peers"),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message is one line naming the extra to install."""


def extra_for(module: str) -> tuple[str, str]:
    """``(pip package, extra)`` that provides the top-level module of ``module`` (default: ``paper``)."""
    top = module.split(".")[0]
    return EXTRA_OF.get(top, (top, "paper"))


def require_extra(module: str, extra: str, what: str = "this feature") -> ModuleType:
    """Import ``module``, or raise :class:`MissingExtraError`: ``"<what> needs <package>:
    pip install 'cntrain[<extra>]'"``."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:  # the module itself, or one it needs
        package = extra_for(exc.name or module)[0]
        raise MissingExtraError(f"{what} needs {package}: pip install 'cntrain[{extra}]'") from exc
