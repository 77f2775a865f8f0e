"""Using a trained IK network: ``cntrain ik solve`` (paper Section 4.2).

A checkpoint of ``cntrain reproduce ik`` (``checkpoints/theta@200.pt``, ``cnt@200.pt``,
``phi@200.pt``, ...) holds the inference network and, under ``"task"``, what rebuilds
the kinematic chain (URDF text, end-effector link), so solving needs nothing else.
Targets that are out of reach get the network's best effort and their FK error; they
never stop the run.

Fast and exact IK (``cntrain ik solve --refine``): :class:`RefinedIK` takes the network's answer as
the single start of a few pytorch-kinematics Jacobian steps
(:func:`~cntrain.baselines.jacobian_ik.refine_ik`); a target still outside the tolerance (1 mm) falls
back to multi-start Jacobian IK, and every answer comes with its FK error, whether it is within the
tolerance and whether it fell back.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from ._extras import require_extra
from .baselines.jacobian_ik import REFINE_ITERATIONS, RefineResult, refine_ik
from .core.checkpoint import CheckpointError, check_network_io, inference_network, read_checkpoint
from .tasks.ik import reach_errors
from .tasks.kinematics import KinematicChain, load_chain

__all__ = ["load_ik", "read_targets", "solve", "format_solutions", "RefinedIK", "refine"]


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


class RefinedIK:
    """IK for a control loop: ``ik(targets: [M, 3]) -> RefineResult`` (``q: [M, D]``, ``error: [M]``
    in metres, ``converged``, ``fell_back``; ``wall_s`` counts the network's forward too).

    The network ``net: [B, 3] -> [B, D]`` (or a :class:`~cntrain.BestByCritic` over several) answers,
    its answer starts ``iterations`` Jacobian steps per target, and a target still ``tolerance`` or
    more away runs multi-start Jacobian IK (``fallback_retries`` starts, ``fallback_iterations``
    iterations; ``fallback=False``: no fallback, the miss is only flagged).  Deterministic."""

    def __init__(self, net: nn.Module, chain: KinematicChain, iterations: int = REFINE_ITERATIONS,
                 tolerance: float = 1e-3, fallback: bool = True, fallback_retries: int = 4,
                 fallback_iterations: int = 50) -> None:
        if iterations < 0 or not tolerance > 0 or fallback_retries < 1 or fallback_iterations < 1:
            raise ValueError(f"iterations must be >= 0 (got {iterations}), tolerance > 0 (got {tolerance}), "
                             "fallback_retries and fallback_iterations >= 1")
        require_extra("pytorch_kinematics", "paper", "Jacobian refinement")
        chain.pk_chain(torch.float32)  # import and build the solver's chain here, not in the first call
        self.net, self.chain = net.eval(), chain
        self.iterations, self.tolerance, self.fallback = iterations, tolerance, fallback
        self.fallback_retries, self.fallback_iterations = fallback_retries, fallback_iterations

    @classmethod
    def load(cls, checkpoint: str | Path, urdf: str | Path | None = None, ee: str | None = None,
             **options: Any) -> RefinedIK:
        """From a checkpoint of ``cntrain reproduce ik`` (:func:`load_ik`); ``options`` as ``__init__``."""
        net, chain = load_ik(checkpoint, urdf, ee)
        return cls(net, chain, **options)

    def __call__(self, targets: Tensor) -> RefineResult:
        """Solve ``targets: [M, 3]`` (metres, the chain's root frame)."""
        if targets.ndim != 2 or targets.shape[1] != 3 or len(targets) == 0:
            raise ValueError(f"targets must have shape [M, 3] with M >= 1, got {list(targets.shape)}")
        t0 = time.perf_counter()
        with torch.no_grad():
            x = targets.float()
            q0 = torch.cat([self.net(x[i : i + 8192]) for i in range(0, len(x), 8192)])
        res = refine_ik(self.chain, targets, q0, self.iterations, self.tolerance, self.fallback,
                        self.fallback_retries, self.fallback_iterations)
        return dataclasses.replace(res, wall_s=time.perf_counter() - t0)


def refine(checkpoint: str | Path, targets: Tensor, iterations: int = REFINE_ITERATIONS,
           urdf: str | Path | None = None, ee: str | None = None, tolerance: float = 1e-3,
           fallback: bool = True) -> tuple[RefineResult, KinematicChain]:
    """``(RefineResult, chain)`` for ``targets: [M, 3]``: :func:`solve`, then Jacobian refinement
    (:class:`RefinedIK`; build one of those to solve many batches with one load)."""
    ik = RefinedIK.load(checkpoint, urdf, ee, iterations=iterations, tolerance=tolerance, fallback=fallback)
    return ik(targets), ik.chain


def format_solutions(targets: Tensor, q: Tensor, err: Tensor, chain: KinematicChain,
                     refined: RefineResult | None = None) -> str:
    """CSV text: target xyz, one column per joint, the FK error in metres; with ``refined``
    (its ``q`` and ``error`` are the ones given) also ``within_tolerance`` and ``fell_back`` (0/1)."""
    head = ["x", "y", "z", *chain.joint_names, "error_m"]
    flags: list[str] = [""] * len(err)
    if refined is not None:
        head += ["within_tolerance", "fell_back"]
        flags = [f",{int(c)},{int(f)}" for c, f in zip(refined.converged.tolist(), refined.fell_back.tolist(),
                                                       strict=True)]
    lines = [",".join(head)]
    for t, qi, e, fl in zip(targets.tolist(), q.tolist(), err.tolist(), flags, strict=True):
        lines.append(",".join(f"{v:.6f}" for v in [*t, *qi]) + f",{e:.6g}" + fl)
    return "\n".join(lines) + "\n"
