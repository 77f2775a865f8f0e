"""What every method of ``cntrain compare`` shares: a counted critic, the validation tracker
and the record of one training run (docs/compare.md, "Protocol").

A budget is a count of critic evaluations, one scored output row ``y[n, b]`` each, for every
method alike.  :class:`CountedCritic` counts them; :class:`Tracker` measures the validation
error about ``points`` times per run, keeps the parameters of the best measurement (what
:class:`~cntrain.CollaborativeTrainer` keeps) and the curve ``[evals, wall_s, metric]``.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

__all__ = ["CountedCritic", "MethodRun", "Tracker", "val_error"]

Critic = Callable[[Tensor, Tensor], Tensor]


class CountedCritic:
    """``critic(x [B, in], y [N, B, out]) -> [N, B]`` that adds ``N * B`` to :attr:`evals` per call."""

    def __init__(self, critic: Critic) -> None:
        self.critic = critic
        self.evals = 0

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        scores = self.critic(x, y)
        self.evals += int(scores.numel())
        return scores


@torch.no_grad()
def val_error(critic: Critic, net: nn.Module, x_val: Tensor, scale: float = 1.0) -> float:
    """``scale * -mean critic(x_val, net(x_val))``: the validation error of one network (the critic
    is minus an error on every task here; ``scale`` converts its unit, e.g. metres to cm)."""
    return scale * -float(critic(x_val, net(x_val).unsqueeze(0)).double().mean())


@dataclass
class MethodRun:
    """One method's training run on one seed."""

    network: nn.Module
    """The best-validated parameters (eval mode)."""
    evals: int
    """Critic evaluations spent in training."""
    wall_s: float
    """Seconds of the training loop, validation included."""
    curve: list[tuple[int, float, float]] = field(default_factory=list)
    """``(evals, wall_s, validation error)`` at every measurement."""
    info: dict[str, float] = field(default_factory=dict)
    """Method-specific figures (steps, generations, ...)."""
    test_error: float | None = None
    """The test error where the method scored itself (SB3 agents); None: the task's ``test_error``."""


class Tracker:
    """Validation measurements of one run: due every ``budget / points`` evaluations (and at 0)."""

    def __init__(self, score: Callable[[nn.Module], float], budget: int, points: int = 20) -> None:
        self.score, self.every = score, max(1, budget // points)
        self.next_at = 0
        self.curve: list[tuple[int, float, float]] = []
        self.best = float("inf")
        self.best_net: nn.Module | None = None
        self.t0 = time.perf_counter()

    def wall(self) -> float:
        """Seconds since the tracker was made (the start of training)."""
        return time.perf_counter() - self.t0

    def due(self, evals: int) -> bool:
        """Whether a measurement is due after ``evals`` evaluations."""
        return evals >= self.next_at

    def measure(self, evals: int, net: nn.Module) -> float:
        """Score ``net`` now, keep a copy if it is the best so far; returns the error."""
        was = net.training
        net.eval()
        error = self.score(net)
        net.train(was)
        self.record(evals, error, net)
        return error

    def record(self, evals: int, error: float, net: nn.Module | None = None) -> None:
        """Add a measurement made elsewhere (CNT's own validation); ``net``: its network to keep."""
        self.curve.append((evals, self.wall(), error))
        if error < self.best:
            self.best = error
            if net is not None:
                self.best_net = copy.deepcopy(net).eval()
        while self.next_at <= evals:
            self.next_at += self.every

    def finish(self, evals: int, net: nn.Module, info: dict[str, float] | None = None) -> MethodRun:
        """The run's record: a last measurement at ``evals`` unless one was just made there."""
        if not self.curve or self.curve[-1][0] != evals:
            self.measure(evals, net)
        best = self.best_net if self.best_net is not None else copy.deepcopy(net).eval()
        return MethodRun(best, evals, self.wall(), list(self.curve), dict(info or {}))
