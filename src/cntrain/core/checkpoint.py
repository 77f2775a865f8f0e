"""Atomic checkpoint files and ``cntrain.load``.

A checkpoint is one ``torch.save`` file holding a dict tagged
``format="cntrain-checkpoint"``.  It is written to a temporary file in the same
folder, flushed to disk and renamed over the target, so a crash never leaves a
half-written checkpoint under the real name.

Checkpoints contain pickled modules (the inference network), so load only files
you trust, as with any ``torch.load(weights_only=False)``.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

__all__ = ["FORMAT", "VERSION", "atomic_save", "save_network", "read_checkpoint", "load", "atomic_write_text"]

FORMAT = "cntrain-checkpoint"
VERSION = 1


def _atomic_replace(path: Path, write: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes files private; results are for people to read
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_save(obj: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """``torch.save(obj, path)`` through a temporary file and a rename."""
    _atomic_replace(Path(path), lambda f: torch.save(obj, f))


def save_network(path: str | os.PathLike[str], network: nn.Module, **extra: Any) -> None:
    """Write a checkpoint holding one inference network (a baseline's, or a trained network kept
    apart from its trainer) and plain data ``extra`` (history, wall time, config...); it loads with
    :func:`load` and :func:`read_checkpoint` like a trainer's checkpoint."""
    reserved = {"format", "version", "inference"} & set(extra)
    if reserved:
        raise ValueError(f"save_network: {sorted(reserved)} are set by the checkpoint itself")
    atomic_save({"format": FORMAT, "version": VERSION, "inference": network, **extra}, path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write a text file through a temporary file and a rename."""
    _atomic_replace(Path(path), lambda f: f.write(text.encode()))


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check a checkpoint; clear errors for missing, truncated or foreign files."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {str(p)!r} does not exist; check the path")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=False)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as exc:
        raise ValueError(
            f"checkpoint {str(p)!r} is truncated or not a torch file ({type(exc).__name__}); "
            "it cannot be read -- use another checkpoint or retrain"
        ) from exc
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise ValueError(
            f"{str(p)!r} is not a cntrain checkpoint (no format={FORMAT!r} tag); "
            "pass a file written by CollaborativeTrainer.save"
        )
    if obj.get("version") != VERSION:
        raise ValueError(
            f"checkpoint {str(p)!r} has version {obj.get('version')}, this cntrain reads "
            f"version {VERSION}"
        )
    return obj


def load(path: str | os.PathLike[str]) -> nn.Module:
    """The inference network saved in a checkpoint (in eval mode)."""
    module = read_checkpoint(path)["inference"]
    if not isinstance(module, nn.Module):
        raise ValueError(f"checkpoint {str(path)!r} holds no inference network")
    return module.eval()
