"""Inverse kinematics as a CNT task (paper Section 4.2, Table 3, Figure 5).

Input: a target end-effector position ``x: [B, 3]`` from the reachable workspace (FK of
joint configurations uniform within the limits).  Output: ``D`` joint angles, mapped
into the joint limits by the network's own output layer::

    q = mid + half_range * tanh(h)        (mid = (lower + upper) / 2, half_range = (upper - lower) / 2)

(``nn.Tanh`` then a per-joint :class:`~cntrain.nets.Affine`), so every output is a
valid configuration and Eq. 1-3 act on the *bounded* angles, the ones the critic
scores.  With ``bounded=False`` the network ends at the last Linear and the critic
applies the same map (the "raw" variant: Eq. 1-3 on pre-tanh values; ablation only).

CNT critic: ``-||FK(g(x)) - x||`` (metres); the configurations that made the targets
are never shown to CNT.  The forward-kinematics task (Section 4.1, Table 2) is here too:
input ``q: [B, D]``, output xyz, critic ``-||FK(q) - g(q)||``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from ..nets import Affine, mlp
from .kinematics import KinematicChain

__all__ = ["bound_layers", "make_network", "target_sampler", "pair_sampler", "ReachCritic", "ik_critic",
           "fk_critic", "reach_errors", "summarize_cm", "Sampler"]

Sampler = Callable[[int, torch.Generator], Tensor]


def bound_layers(chain: KinematicChain) -> list[nn.Module]:
    """``[Tanh, Affine(half_range, mid)]``: maps any real vector into the joint limits."""
    mid, half = (chain.lower + chain.upper) / 2, (chain.upper - chain.lower) / 2
    return [nn.Tanh(), Affine(half.tolist(), mid.tolist())]


def make_network(chain: KinematicChain, hidden: Sequence[int] = (200, 200, 200),
                 bounded: bool = True) -> nn.Module:
    """IK network ``x: [B, 3] -> q: [B, D]``: ReLU MLP, then (``bounded``) the limit map."""
    net = mlp(3, hidden, chain.dof)
    return nn.Sequential(*net, *bound_layers(chain)) if bounded else net


def target_sampler(chain: KinematicChain) -> Sampler:
    """Reachable targets ``[B, 3]`` (float32): FK of uniform configurations."""
    def sample(batch_size: int, generator: torch.Generator) -> Tensor:
        return chain.fk(chain.sample(batch_size, generator))
    return sample


def pair_sampler(chain: KinematicChain, restrict: tuple[int, float, float] | None = None
                 ) -> Callable[[int, torch.Generator], tuple[Tensor, Tensor]]:
    """Supervised pairs ``(x = FK(q): [B, 3], q: [B, D])``; ``restrict = (joint, lo, hi)``
    draws that joint uniformly in ``[lo, hi]`` instead of its full range (ensemble baseline)."""
    def sample(batch_size: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
        q = chain.sample(batch_size, generator)
        if restrict is not None:
            j, lo, hi = restrict
            frac = (q[:, j] - float(chain.lower[j])) / float(chain.upper[j] - chain.lower[j])
            q[:, j] = lo + frac * (hi - lo)
        return chain.fk(q), q
    return sample


class ReachCritic:
    """``critic(x: [B, 3], y: [N, B, D]) -> -||FK(q) - x||: [N, B]``; ``bounded=False``
    maps raw outputs into the limits first (same map as :func:`bound_layers`).  A class
    rather than a closure so that it pickles into checkpoints (``BestByCritic``, the
    ensemble's :class:`~cntrain.baselines.ik.ClosestReach`): it pickles the chain as plain
    data (:meth:`KinematicChain.to_dict`) and rebuilds it on first use."""

    def __init__(self, chain: KinematicChain, bounded: bool = True) -> None:
        self.chain_spec = chain.to_dict()
        self._chain: KinematicChain | None = chain
        self.bound = None if bounded else nn.Sequential(*bound_layers(chain))

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_chain": None}

    @property
    def chain(self) -> KinematicChain:
        if self._chain is None:
            self._chain = KinematicChain.from_dict(self.chain_spec)
        return self._chain

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        q = y if self.bound is None else self.bound(y)
        scores: Tensor = -(self.chain.fk(q) - x.unsqueeze(0)).norm(dim=-1)
        return scores


def ik_critic(chain: KinematicChain, bounded: bool = True) -> Callable[[Tensor, Tensor], Tensor]:
    """The IK critic of Section 4.2 (:class:`ReachCritic`)."""
    return ReachCritic(chain, bounded)


def fk_critic(chain: KinematicChain) -> Callable[[Tensor, Tensor], Tensor]:
    """``critic(q: [B, D], y: [N, B, 3]) -> -||FK(q) - y||: [N, B]`` (the FK task)."""
    def critic(q: Tensor, y: Tensor) -> Tensor:
        scores: Tensor = -(chain.fk(q).unsqueeze(0) - y).norm(dim=-1)
        return scores
    critic.__qualname__ = "fk_critic"
    return critic


@torch.no_grad()
def reach_errors(net: nn.Module, chain: KinematicChain, x: Tensor,
                 chunk: int = 8192) -> tuple[Tensor, Tensor]:
    """``(q: [M, D], ||FK(net(x)) - x||: [M])`` for targets ``x: [M, 3]`` (metres)."""
    qs = [net(x[i : i + chunk]) for i in range(0, len(x), chunk)]
    q = torch.cat(qs)
    return q, (chain.fk(q) - x).norm(dim=-1)


def summarize_cm(to_target: Tensor, to_jacobian: Tensor | None = None) -> dict[str, float]:
    """Table 3 metrics from distances in metres: mean/std in cm to the target, to the
    Jacobian-IK end-effector (``mean_vs_jacobian``), fractions within 1 cm and 1 mm."""
    d = to_target.double()
    row = {"mean": 100 * float(d.mean()), "std": 100 * float(d.std()),
           "within_1cm": float((d < 0.01).double().mean()), "within_1mm": float((d < 0.001).double().mean())}
    if to_jacobian is not None:
        row["mean_vs_jacobian"] = 100 * float(to_jacobian.double().mean())
        row["std_vs_jacobian"] = 100 * float(to_jacobian.double().std())
    return row
