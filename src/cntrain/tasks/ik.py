"""Inverse kinematics as a CNT task (paper Section 4.2, Table 3, Figure 5).

Input: a target end-effector position ``x: [B, 3]`` from the reachable workspace (FK of
joint configurations uniform within the limits).  Output: ``D`` joint angles, mapped
into the joint limits by the network's own output layer::

    q = mid + half_range * tanh(h)        (mid = (lower + upper) / 2, half_range = (upper - lower) / 2)

(``nn.Tanh`` then a per-joint :class:`~cntrain.nets.Affine`), so every output is a
valid configuration and Eq. 1-3 act on the *bounded* angles, the ones the critic
scores.

CNT critic: ``-||FK(g(x)) - x||`` (metres); the configurations that made the targets
are never shown to CNT.  The forward-kinematics task (Section 4.1, Table 2) is here too:
input ``q: [B, D]``, output xyz, critic ``-||FK(q) - g(q)||``.  :func:`ik_task` and
:func:`fk_task` bundle each as a :class:`~cntrain.tasks.base.Task`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from ..nets import Affine, mlp
from .base import Task
from .kinematics import KinematicChain

__all__ = ["IK_PAPER", "FK_PAPER", "bound_layers", "make_network", "target_sampler", "pair_sampler",
           "ReachCritic", "ik_critic", "fk_critic", "reach_errors", "summarize_cm", "fk_distances",
           "summarize_fk", "ik_task", "fk_task", "Sampler"]

Sampler = Callable[[int, torch.Generator], Tensor]

# Table 3 of the paper: cm between the model's end-effector and the Jacobian IK solution's, 100 targets.
IK_PAPER: dict[str, dict[str, float]] = {
    "phi@200": {"mean": 6.4, "std": 1.52}, "theta1@200": {"mean": 4.20, "std": 0.71},
    "theta2@200": {"mean": 4.10, "std": 0.72}, "theta3@200": {"mean": 4.15, "std": 0.71},
    "ensemble@200": {"mean": 2.98, "std": 0.78},
    "phi@1000": {"mean": 6.13, "std": 1.65}, "theta1@1000": {"mean": 2.12, "std": 0.23},
    "theta2@1000": {"mean": 2.12, "std": 0.23}, "theta3@1000": {"mean": 2.19, "std": 0.23},
    "ensemble@1000": {"mean": 2.26, "std": 0.31},
    "phi@3000": {"mean": 5.91, "std": 1.55}, "theta1@3000": {"mean": 0.56, "std": 0.18},
    "theta2@3000": {"mean": 0.53, "std": 0.15}, "theta3@3000": {"mean": 0.54, "std": 0.19},
    "ensemble@3000": {"mean": 2.07, "std": 0.26},
}
# Table 2 of the paper: mean Euclidean distance (cm) and its standard deviation.
FK_PAPER: dict[str, dict[str, float]] = {
    "phi": {"mean": 3.57, "std": 0.41}, "theta1": {"mean": 3.71, "std": 0.41},
    "theta2": {"mean": 3.66, "std": 0.39}, "theta3": {"mean": 3.69, "std": 0.45}}


def bound_layers(chain: KinematicChain) -> list[nn.Module]:
    """``[Tanh, Affine(half_range, mid)]``: maps any real vector into the joint limits."""
    mid, half = (chain.lower + chain.upper) / 2, (chain.upper - chain.lower) / 2
    return [nn.Tanh(), Affine(half.tolist(), mid.tolist())]


def make_network(chain: KinematicChain, hidden: Sequence[int] = (200, 200, 200)) -> nn.Module:
    """IK network ``x: [B, 3] -> q: [B, D]``: ReLU MLP, then the limit map (:func:`bound_layers`)."""
    return nn.Sequential(*mlp(3, hidden, chain.dof), *bound_layers(chain))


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
    """``critic(x: [B, 3], y: [N, B, D]) -> -||FK(y) - x||: [N, B]`` for joint angles ``y``.  A class
    rather than a closure so that checkpoints can hold it as data (``BestByCritic``, the
    ensemble's :class:`~cntrain.baselines.ik.ClosestReach`): its spec is the chain as plain
    data (:meth:`KinematicChain.to_dict`), rebuilt on first use."""

    def __init__(self, chain: KinematicChain) -> None:
        self.chain_spec = chain.to_dict()
        self._chain: KinematicChain | None = chain

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_chain": None}

    @property
    def chain(self) -> KinematicChain:
        if self._chain is None:
            self._chain = KinematicChain.from_dict(self.chain_spec)
        return self._chain

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        scores: Tensor = -(self.chain.fk(y) - x.unsqueeze(0)).norm(dim=-1)
        return scores


def ik_critic(chain: KinematicChain) -> Callable[[Tensor, Tensor], Tensor]:
    """The IK critic of Section 4.2 (:class:`ReachCritic`)."""
    return ReachCritic(chain)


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


@torch.no_grad()
def fk_distances(net: nn.Module, chain: KinematicChain, q: Tensor) -> Tensor:
    """``||FK(q) - net(q)||: [M]`` in metres for ``q: [M, D]`` (the FK task's error)."""
    d: Tensor = (chain.fk(q) - net(q)).norm(dim=-1)
    return d


def summarize_fk(d: Tensor) -> dict[str, float]:
    """Table 2's row from distances in metres: mean and std in cm, plus median and max."""
    return {"mean": 100 * float(d.mean()), "std": 100 * float(d.std()), "median": 100 * float(d.median()),
            "max": 100 * float(d.max())}


def ik_task(chain: KinematicChain, hidden: Sequence[int] = (200, 200, 200), n_test: int = 10_000,
            test_seed: int = 2019, reference_q: Tensor | None = None, first: int = 100) -> Task:
    """The IK task (Table 3) on ``chain``: targets :func:`target_sampler`, critic :func:`ik_critic`,
    networks :func:`make_network` ``(chain, hidden)``.  ``evaluate`` gives one network's
    :func:`summarize_cm` row over ``n_test`` test targets (seed ``test_seed``), and the same over the
    first ``first`` of them (key ``first{first}``, the paper's 100-target test set); with
    ``reference_q: [n_test, D]`` (the Jacobian-IK solutions of those targets) it adds the distance
    to the reference's end-effector (``mean_vs_jacobian``, the paper's metric)."""
    sample = target_sampler(chain)
    x_test = sample(n_test, torch.Generator().manual_seed(test_seed))
    ref_xyz = None if reference_q is None else chain.fk(reference_q.to(x_test.dtype))

    def evaluate(net: nn.Module) -> dict[str, Any]:
        q, err = reach_errors(net, chain, x_test)
        vs = None if ref_xyz is None else (chain.fk(q) - ref_xyz).norm(dim=-1)
        head = summarize_cm(err[:first], None if vs is None else vs[:first])
        return {**summarize_cm(err, vs), f"first{first}": head}

    return Task("ik", sample=sample, critic=ik_critic(chain),
                make_network=lambda: make_network(chain, hidden), evaluate=evaluate, paper=IK_PAPER)


def fk_task(chain: KinematicChain, hidden: Sequence[int] = (200, 200, 200), n_test: int = 10_000,
            test_seed: int = 2019) -> Task:
    """The FK task (Table 2) on ``chain``: joint angles uniform within the limits, critic
    :func:`fk_critic`, networks ``mlp(D, hidden, 3)``; ``evaluate`` gives one network's
    :func:`summarize_fk` row over ``n_test`` test configurations (seed ``test_seed``)."""

    def sample(batch_size: int, generator: torch.Generator) -> Tensor:
        return chain.sample(batch_size, generator)

    q_test = sample(n_test, torch.Generator().manual_seed(test_seed))

    def evaluate(net: nn.Module) -> dict[str, float]:
        return summarize_fk(fk_distances(net, chain, q_test))

    return Task("fk", sample=sample, critic=fk_critic(chain), make_network=lambda: mlp(chain.dof, hidden, 3),
                evaluate=evaluate, paper=FK_PAPER)
