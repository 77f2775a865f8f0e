"""REINFORCE: the model-free policy-gradient peer of CNT (Williams 1992), issue 29.

The same network and critic: the network's output is the mean of a Gaussian
``y ~ N(g(x), diag(exp(log_std))^2)`` with a learned state-independent ``log_std``; each input
gets one sampled output, scored by the critic (one evaluation each, so a step costs ``batch``).
The score-function gradient ``E[(r - b(x)) grad log p(y | x)]`` uses a learned baseline ``b``
(an MLP of one hidden layer on standardised inputs, regressed on the scores), the advantage
normalised per batch; Adam for both.  The trained network is the mean ``g`` itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ..compare_core import CountedCritic, MethodRun, Tracker
from ..core.schedule import lr_at
from ..nets import mlp

__all__ = ["ReinforceSettings", "check_settings", "train_reinforce"]


@dataclass(frozen=True)
class ReinforceSettings:
    """One setting of REINFORCE (a point of its tuning grid)."""

    lr: float = 1e-3
    """Adam learning rate of the policy (network and log-std)."""
    std_init: float = 0.1
    """Initial standard deviation of the Gaussian head (output units)."""
    batch: int = 256
    """Inputs per step (one sampled output each)."""
    baseline_lr: float = 1e-3
    """Adam learning rate of the baseline."""
    lr_final: float | None = None
    """None: the policy's rate stays ``lr`` (the tuning grids); a rate: it goes from ``lr`` to this
    by a cosine over the budget's steps (``core.schedule.lr_at``; CNT's ik recipe: 1e-3 to 5e-5)."""


def check_settings(s: ReinforceSettings) -> None:
    """``ValueError`` unless REINFORCE can run ``s``: batch >= 2 (its advantages are normalised per
    batch), rates and std finite and > 0."""
    rates = (s.lr, s.std_init, s.baseline_lr) + (() if s.lr_final is None else (s.lr_final,))
    if s.batch < 2 or not all(math.isfinite(v) and v > 0 for v in rates):
        raise ValueError(f"REINFORCE settings: batch must be >= 2 (its advantages are normalised per "
                         f"batch) and the rates and std finite and > 0: {s}")


def train_reinforce(
    make_network: Callable[[], nn.Module], sample: Callable[[int, torch.Generator], Tensor],
    critic: Callable[[Tensor, Tensor], Tensor], *, budget: int, settings: ReinforceSettings, seed: int,
    score: Callable[[nn.Module], float], points: int = 20,
) -> MethodRun:
    """``budget // batch`` policy-gradient steps from a fresh ``make_network()`` (seeded by ``seed``);
    ``score(net)``: validation error.  Returns the best-validated mean network."""
    s = settings
    check_settings(s)
    gen = torch.Generator().manual_seed(seed)
    probe = sample(s.batch, gen)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = make_network()
        out_dim = int(net(probe[:1]).shape[-1])
        baseline = mlp(probe.shape[-1], [64], 1)
    x_mean, x_std = probe.mean(0), probe.std(0).clamp_min(1e-8)
    log_std = nn.Parameter(torch.full((out_dim,), math.log(s.std_init)))
    opt = torch.optim.Adam([*net.parameters(), log_std], lr=s.lr)
    b_opt = torch.optim.Adam(baseline.parameters(), lr=s.baseline_lr)
    counted = CountedCritic(critic)
    steps = budget // s.batch
    tracker = Tracker(score, budget, points)
    tracker.measure(0, net)
    for step in range(steps):
        if s.lr_final is not None:
            for group in opt.param_groups:
                group["lr"] = lr_at(step, steps, s.lr, "cosine", s.lr_final, 0)
        x = sample(s.batch, gen)
        mean = net(x)  # [B, out]
        std = log_std.exp()
        noise = torch.randn(mean.shape, generator=gen, dtype=mean.dtype)
        y = (mean + std * noise).detach()
        with torch.no_grad():
            r = counted(x, y.unsqueeze(0))[0]  # [B]
        b = baseline((x - x_mean) / x_std).squeeze(-1)
        adv = r - b.detach()
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        log_p = torch.distributions.Normal(mean, std).log_prob(y).sum(-1)  # [B]
        loss = -(adv * log_p).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        b_loss = (b - r).pow(2).mean()
        b_opt.zero_grad(set_to_none=True)
        b_loss.backward()
        b_opt.step()
        if tracker.due(counted.evals):
            tracker.measure(counted.evals, net)
    info = {"steps": float(steps), "final_std": float(log_std.detach().exp().mean())}
    return tracker.finish(counted.evals, net, info)
