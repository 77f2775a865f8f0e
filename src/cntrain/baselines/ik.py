"""Learned IK baselines of Table 3 (paper Section 4.2) besides phi, and the gradient oracle.

* **ensemble** (after the paper's reference [3], networks for different fixed joint
  positions): ``parts`` (6) supervised networks, member ``k`` trained only on
  configurations whose joint ``joint`` (default right_j0, the base yaw, which decides
  which side of the robot the arm reaches from) lies in the k-th of ``parts`` equal
  ranges of its limits; the other joints stay uniform over their limits.  At inference
  every member proposes angles and the one whose FK lands closest to the target is
  returned (:class:`ClosestReach`) -- so the ensemble uses FK at inference, which the
  other networks do not.
* **oracle** (beyond the paper): the same network as CNT trained by backprop through
  the differentiable FK on ``mean ||FK(g(x)) - x||`` -- how far full gradient
  information gets with the same architecture and samples.

phi itself is :func:`cntrain.baselines.supervised.train_supervised` on
``(x, q)`` pairs (:func:`cntrain.tasks.ik.pair_sampler`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torch import Tensor, nn

from ..core.ensemble import BestByCritic
from ..tasks.ik import ReachCritic, Sampler, pair_sampler
from ..tasks.kinematics import KinematicChain
from .supervised import SupervisedResult, train_supervised

Critic = Callable[[Tensor, Tensor], Tensor]

__all__ = ["ClosestReach", "joint_ranges", "train_partitioned", "train_oracle"]


class ClosestReach(BestByCritic):
    """Inference of the ensemble: ``x: [B, 3] -> q: [B, D]`` of the member whose FK is
    closest to ``x`` (ties to the lower index): :class:`BestByCritic` with the IK critic."""

    def __init__(self, members: list[nn.Module], chain: KinematicChain) -> None:
        super().__init__(members, ReachCritic(chain))


def joint_ranges(chain: KinematicChain, joint: int, parts: int) -> list[tuple[float, float]]:
    """``parts`` equal, adjacent ranges covering joint ``joint``'s limits."""
    if not 0 <= joint < chain.dof or parts < 1:
        raise ValueError(f"ensemble joint must be in [0, {chain.dof}) and parts >= 1, got {joint}, {parts}")
    lo, hi = float(chain.lower[joint]), float(chain.upper[joint])
    step = (hi - lo) / parts
    return [(lo + k * step, lo + (k + 1) * step) for k in range(parts)]


def train_partitioned(model: Callable[[], nn.Module], chain: KinematicChain, critic: Critic,
                      joint: int = 0, parts: int = 6, seed: int = 0, **train: Any
                      ) -> tuple[ClosestReach, list[SupervisedResult]]:
    """Train the ``parts`` members (seeds ``seed + k``) with :func:`train_supervised`
    (``train``: its keyword arguments); returns the closest-reach module and the results."""
    results = []
    for k, (lo, hi) in enumerate(joint_ranges(chain, joint, parts)):
        results.append(train_supervised(model, pair_sampler(chain, (joint, lo, hi)), None, critic,
                                        seed=seed + k, desc=f"ensemble {k + 1}/{parts}", **train))
    return ClosestReach([r.network for r in results], chain).eval(), results


def train_oracle(model: Callable[[], nn.Module], chain: KinematicChain, sample: Sampler, critic: Critic,
                 **train: Any) -> SupervisedResult:
    """The gradient oracle: minimise ``mean ||FK(g(x)) - x||`` by backprop through FK."""
    def objective(x: Tensor, q: Tensor) -> Tensor:
        loss: Tensor = (chain.fk(q) - x).norm(dim=-1).mean()
        return loss

    return train_supervised(model, sample, None, critic, objective=objective, desc="oracle", **train)
