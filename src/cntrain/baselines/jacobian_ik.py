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
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torch import Tensor

from ..tasks.kinematics import KinematicChain

__all__ = ["JacobianResult", "jacobian_ik"]

DAMPING = 1e-6  # lambda^2 of the damped least-squares step (see the module docstring)


@dataclass
class JacobianResult:
    q: Tensor  # [M, D] solutions (within the joint limits)
    error: Tensor  # [M] ||FK(q) - target|| in metres (hand FK, float64)
    converged: Tensor  # [M] bool, error < tolerance
    wall_s: float  # solver time for all M targets

    @property
    def success_rate(self) -> float:
        return float(self.converged.double().mean())

    @property
    def seconds_per_solution(self) -> float:
        return self.wall_s / len(self.error)


def jacobian_ik(chain: KinematicChain, targets: Tensor, retries: int = 8, max_iterations: int = 100,
                tolerance: float = 1e-3, seed: int = 0, chunk: int = 2500,
                damping: float = DAMPING) -> JacobianResult:
    """Solve ``targets: [M, 3]`` (metres) position-only; chunks of ``chunk`` targets per solve;
    ``damping`` is lambda^2 of the damped least-squares step."""
    import pytorch_kinematics as pk

    if retries < 1 or max_iterations < 1 or not tolerance > 0:
        raise ValueError("retries and max_iterations must be >= 1 and tolerance > 0")
    dtype = torch.float32
    serial = chain.pk_chain(dtype)
    limits = torch.stack([chain.lower, chain.upper], dim=1).to(dtype)  # [D, 2]
    gen = torch.Generator().manual_seed(seed)
    starts = torch.cat([chain.neutral.to(dtype).unsqueeze(0), chain.sample(retries - 1, gen, dtype)])
    solver = pk.PseudoInverseIK(serial, pos_tolerance=tolerance, rot_tolerance=4.0, retry_configs=starts,
                                joint_limits=limits, max_iterations=max_iterations, orientation_weight=0.0,
                                regularlization=damping,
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
