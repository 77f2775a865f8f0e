"""Using a trained IK network: ``cntrain ik solve`` (paper Section 4.2).

A checkpoint of ``cntrain reproduce ik`` (``checkpoints/theta@200.pt``, ``cnt@200.pt``,
``phi@200.pt``, ...) holds the inference network and, under ``"task"``, what rebuilds
the kinematic chain (URDF text, end-effector link), so solving needs nothing else.
Targets that are out of reach get the network's best effort and their FK error; they
never stop the run.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from .core.checkpoint import CheckpointError, check_network_io, inference_network, read_checkpoint
from .tasks.ik import reach_errors
from .tasks.kinematics import KinematicChain, load_chain

__all__ = ["load_ik", "read_targets", "solve", "format_solutions"]


def load_ik(path: str | Path, urdf: str | Path | None = None, ee: str | None = None
            ) -> tuple[nn.Module, KinematicChain]:
    """``(network x: [B, 3] -> q: [B, D], chain)`` from a checkpoint; ``urdf``/``ee``
    override the chain stored in it (needed for checkpoints that store none)."""
    ck = read_checkpoint(path, kind="ik")
    net = inference_network(ck, path)
    saved = ck.get("task")
    task: dict[str, Any] = saved if isinstance(saved, dict) else {}
    if urdf is not None:
        _check_urdf(urdf)
        chain = load_chain(urdf, ee)
    elif isinstance(task.get("chain"), dict):
        try:
            chain = KinematicChain.from_dict(task["chain"])
        except (KeyError, TypeError) as exc:
            raise CheckpointError(f"checkpoint {str(path)!r} stores a kinematic chain of the wrong layout "
                                  f"({exc}); pass --urdf PATH --ee LINK") from None
    else:
        raise ValueError(f"checkpoint {str(path)!r} stores no kinematic chain; pass --urdf PATH --ee LINK")
    if task.get("raw"):  # trained with Eq. 1-3 on pre-tanh outputs: the bounding is outside the network
        from .tasks.ik import bound_layers

        net = nn.Sequential(net, *bound_layers(chain)).eval()
    check_network_io(net, path, 3, chain.dof, "IK targets x, y, z", f"{chain.dof} joint angles of the chain")
    return net, chain


def _check_urdf(urdf: str | Path) -> None:
    """A readable text file, or a one-line error naming ``--urdf`` (the parser then checks the XML)."""
    p = Path(urdf)
    if p.is_file():
        try:
            p.read_bytes().decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError(f"URDF file {str(p)!r} is not a text (UTF-8) file; pass a URDF (XML) file "
                             "with --urdf") from None
        except OSError as exc:
            raise ValueError(f"URDF file {str(p)!r} cannot be read ({exc.strerror or exc}); "
                             "pass a readable file with --urdf") from None
    elif p.exists():
        raise ValueError(f"URDF {str(p)!r} is not a file; pass a URDF (XML) file with --urdf")


def read_targets(path: str | Path) -> Tensor:
    """Targets ``[M, 3]`` (metres, the chain's root frame) from ``.npy`` or ``.csv``
    (three numbers per row; a header row is skipped)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"targets file {str(p)!r} does not exist; pass --targets FILE.csv|FILE.npy")
    if p.suffix == ".npy":
        try:
            arr = np.load(p, allow_pickle=False)
        except ValueError as exc:
            raise ValueError(f"targets file {str(p)!r} is not a numeric .npy array: {exc}") from None
    elif p.suffix == ".csv":
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            raise ValueError(f"targets file {str(p)!r} is not a text (UTF-8) CSV file") from None
        rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
        try:
            start = 0 if rows and _numeric(rows[0]) else 1
            arr = np.array([[float(c) for c in r] for r in rows[start:]], dtype=np.float64)
        except ValueError:
            raise ValueError(f"targets file {str(p)!r}: every row after an optional header must hold "
                             "three numbers x,y,z") from None
    else:
        raise ValueError(f"targets file {str(p)!r} must end in .csv or .npy")
    if arr.ndim == 1 and arr.size == 3:
        arr = arr.reshape(1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"targets file {str(p)!r} must hold rows of x,y,z, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"targets file {str(p)!r} holds NaN or inf")
    return torch.as_tensor(arr, dtype=torch.float32)


def _numeric(row: list[str]) -> bool:
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return True


def solve(checkpoint: str | Path, targets: Tensor, urdf: str | Path | None = None, ee: str | None = None
          ) -> tuple[Tensor, Tensor, KinematicChain]:
    """``(q: [M, D], FK error in metres: [M], chain)`` for ``targets: [M, 3]``."""
    net, chain = load_ik(checkpoint, urdf, ee)
    q, err = reach_errors(net, chain, targets)
    return q, err, chain


def format_solutions(targets: Tensor, q: Tensor, err: Tensor, chain: KinematicChain) -> str:
    """CSV text: target xyz, one column per joint, the FK error in metres."""
    head = ["x", "y", "z", *chain.joint_names, "error_m"]
    lines = [",".join(head)]
    for t, qi, e in zip(targets.tolist(), q.tolist(), err.tolist(), strict=True):
        lines.append(",".join(f"{v:.6f}" for v in [*t, *qi]) + f",{e:.6g}")
    return "\n".join(lines) + "\n"
