"""Jacobian IK, the paper's "upper bound" (Section 4.2, Table 3): pytorch-kinematics'
batched damped-least-squares solver (``PseudoInverseIK``), position only.

Every target gets ``retries`` starts: the chain's neutral pose first, then
configurations uniform within the joint limits (seeded).  A start stops once it is
within ``tolerance`` of the target (1 mm); the solution kept per target is a
converged start if any, else the start that ended closest.  Orientation is ignored:
its weight in the least-squares step is 0 and its tolerance is above pi.

The damping term lambda^2 defaults to ``DAMPING`` (1e-6) instead of the library's 1e-9: in
float32, 1e-9 added to the entries of J J^T is lost to rounding, so at a singular configuration
(a 3-joint test chain) the solve failed with "input matrix is singular".  On the Sawyer both
values solve all of the quick run's 10,000 targets to 1 mm.

:func:`refine_ik` is the same solver started once per target from a given configuration (a trained
IK network's answer): ``PseudoInverseIK`` takes one set of starts shared by all targets
(``retry_configs: [R, D]``), but its ``solve`` also accepts a batch of per-target starts
``initial_config: [M, R, D]``, which the constructor's shape check refuses; so the solver is built
with the first start and then given ``initial_config = q0.unsqueeze(1)`` (``R = 1``).  Each step is
projected onto the joint limits (``clamp_to_limits``), a target leaves the batch once within
``tolerance`` (checked after iterations 1, 2, 4, 8, ...), and a target still outside it after the
``iterations`` steps goes to :func:`jacobian_ik` (multi-start), ``fell_back`` marking it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torch import Tensor

from .._extras import require_extra
from ..tasks.kinematics import KinematicChain

__all__ = ["JacobianResult", "RefineResult", "jacobian_ik", "refine_ik", "REFINE_ITERATIONS"]

DAMPING = 1e-6  # lambda^2 of the damped least-squares step (see the module docstring)
REFINE_ITERATIONS = 20  # refine_ik's default K (docs/kinematics.md, "Fast and exact IK": the measurement)


@dataclass
class JacobianResult:
    """Multi-start Jacobian IK solutions for ``M`` targets."""

    q: Tensor  # [M, D] solutions (within the joint limits)
    error: Tensor  # [M] ||FK(q) - target|| in metres (hand FK, float64)
    converged: Tensor  # [M] bool, error < tolerance
    wall_s: float  # solver time for all M targets

    @property
    def success_rate(self) -> float:
        """Fraction of targets within the tolerance."""
        return float(self.converged.double().mean())

    @property
    def seconds_per_solution(self) -> float:
        """Solver wall seconds per target."""
        return self.wall_s / len(self.error)


def jacobian_ik(chain: KinematicChain, targets: Tensor, retries: int = 8, max_iterations: int = 100,
                tolerance: float = 1e-3, seed: int = 0, chunk: int = 2500,
                damping: float = DAMPING, limit_iterations: int = 10) -> JacobianResult:
    """Solve ``targets: [M, 3]`` (metres) position-only; chunks of ``chunk`` targets per solve;
    ``damping`` is lambda^2 of the damped least-squares step; ``limit_iterations`` clamped steps
    (the library's ``num_limit_refinement_iterations``) follow the wrap and clamp into the limits."""
    import pytorch_kinematics as pk

    if retries < 1 or max_iterations < 1 or not tolerance > 0 or limit_iterations < 0:
        raise ValueError("retries and max_iterations must be >= 1, tolerance > 0 and limit_iterations >= 0")
    dtype = torch.float32
    serial = chain.pk_chain(dtype)
    limits = torch.stack([chain.lower, chain.upper], dim=1).to(dtype)  # [D, 2]
    gen = torch.Generator().manual_seed(seed)
    starts = torch.cat([chain.neutral.to(dtype).unsqueeze(0), chain.sample(retries - 1, gen, dtype)])
    solver = pk.PseudoInverseIK(serial, pos_tolerance=tolerance, rot_tolerance=4.0, retry_configs=starts,
                                joint_limits=limits, max_iterations=max_iterations, orientation_weight=0.0,
                                regularlization=damping, num_limit_refinement_iterations=limit_iterations,
                                early_stopping_any_converged=True, early_stopping_no_improvement=None)
    qs = []
    t0 = time.perf_counter()
    for start in range(0, len(targets), chunk):
        x = targets[start : start + chunk].to(dtype)
        sol = solver.solve(pk.Transform3d(pos=x, dtype=dtype))
        err = torch.where(sol.converged, torch.zeros_like(sol.err_pos), sol.err_pos + 1.0)  # converged first
        best = err.argmin(dim=1)
        qs.append(sol.solutions[torch.arange(len(x)), best])
    wall = time.perf_counter() - t0
    q = torch.cat(qs)
    error = (chain.fk(q.double()) - targets.double()).norm(dim=-1)
    return JacobianResult(q=q, error=error, converged=error < tolerance, wall_s=wall)


@dataclass
class RefineResult:
    """Refined solutions for ``M`` targets; ``converged`` is False exactly where ``error >= tolerance``."""

    q: Tensor  # [M, D] solutions (within the joint limits)
    error: Tensor  # [M] ||FK(q) - target|| in metres (hand FK, float64)
    converged: Tensor  # [M] bool, error < tolerance
    fell_back: Tensor  # [M] bool, the refinement missed the tolerance and multi-start Jacobian IK ran
    wall_s: float  # refinement and fallback time for all M targets (not the network's forward)

    @property
    def success_rate(self) -> float:
        """Fraction of targets within the tolerance."""
        return float(self.converged.double().mean())


def _errors(chain: KinematicChain, q: Tensor, x: Tensor) -> Tensor:
    """``||FK(q) - x||: [M]`` (metres, float64) for ``q: [M, D]``, ``x: [M, 3]``."""
    err: Tensor = (chain.fk(q.double()) - x.double()).norm(dim=-1)
    return err


def _check_refine(chain: KinematicChain, targets: Tensor, q0: Tensor, iterations: int, tolerance: float,
                  chunk: int) -> None:
    if targets.ndim != 2 or targets.shape[1] != 3 or len(targets) == 0:
        raise ValueError(f"targets must have shape [M, 3] with M >= 1, got {list(targets.shape)}")
    if q0.shape != (len(targets), chain.dof):
        raise ValueError(f"initial configurations q0 must have shape [M, D] = [{len(targets)}, {chain.dof}] "
                         f"(one per target, the chain's {chain.dof} joints), got {list(q0.shape)}")
    if not (bool(torch.isfinite(targets).all()) and bool(torch.isfinite(q0).all())):
        raise ValueError("targets and initial configurations q0 must be finite (no NaN or inf)")
    if iterations < 0 or not tolerance > 0:
        raise ValueError(f"iterations must be >= 0 and tolerance > 0, got {iterations} and {tolerance}")
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")


def refine_ik(chain: KinematicChain, targets: Tensor, q0: Tensor, iterations: int = REFINE_ITERATIONS,
              tolerance: float = 1e-3, fallback: bool = True, fallback_retries: int = 4,
              fallback_iterations: int = 50, fallback_limit_iterations: int = 2, seed: int = 0,
              damping: float = DAMPING, chunk: int = 2048) -> RefineResult:
    """``iterations`` Jacobian steps from one start per target, ``q0: [M, D]`` (clamped into the
    limits first), for ``targets: [M, 3]`` (metres, position only), ``chunk`` targets per solve;
    targets left outside ``tolerance`` get :func:`jacobian_ik` (``fallback_retries`` starts,
    ``fallback_iterations`` iterations, ``fallback_limit_iterations``, ``seed``) unless ``fallback``
    is False, and keep whichever answer is closer.  Deterministic: the same inputs give the same
    result."""
    pk = require_extra("pytorch_kinematics", "paper", "Jacobian refinement")
    _check_refine(chain, targets, q0, iterations, tolerance, chunk)
    dtype = torch.float32
    serial = chain.pk_chain(dtype)
    x = targets.to(dtype)
    t0 = time.perf_counter()
    q = q0.to(dtype).clamp(chain.lower.to(dtype), chain.upper.to(dtype))
    error = _errors(chain, q, targets)
    todo = torch.nonzero(error >= tolerance).squeeze(1)  # [R] indices still outside the tolerance
    done, step = 0, 1
    while done < iterations and len(todo):
        k = min(step, iterations - done)  # rounds of 1, 1, 2, 4, ... iterations; converged targets leave
        for part in todo.split(chunk):
            solver = pk.PseudoInverseIK(serial, pos_tolerance=tolerance, rot_tolerance=4.0,
                                        retry_configs=q[part[:1]], max_iterations=k, orientation_weight=0.0,
                                        regularlization=damping, early_stopping_any_converged=True,
                                        early_stopping_no_improvement=None, clamp_to_limits=True,
                                        enforce_joint_limits=False)
            solver.initial_config = q[part].unsqueeze(1)  # [R, 1, D]: one start per target (module docstring)
            q[part] = solver.solve(pk.Transform3d(pos=x[part], dtype=dtype)).solutions[:, 0]
        error[todo] = _errors(chain, q[todo], targets[todo])
        todo = todo[error[todo] >= tolerance]
        done, step = done + k, (1 if done == 0 else 2 * k)
    fell_back = torch.zeros(len(targets), dtype=torch.bool)
    if fallback and len(todo):
        res = jacobian_ik(chain, targets[todo], fallback_retries, fallback_iterations, tolerance, seed,
                          damping=damping, limit_iterations=fallback_limit_iterations)
        better = res.error < error[todo]
        q[todo[better]], error[todo[better]] = res.q[better], res.error[better]
        fell_back[todo] = True
    wall = time.perf_counter() - t0
    return RefineResult(q=q, error=error, converged=error < tolerance, fell_back=fell_back, wall_s=wall)
