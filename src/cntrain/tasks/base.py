"""The task interface: what CNT needs from a problem, and how its result is judged.

A task is an input sampler and a critic (paper Section 3: the critic scores each
network's output, higher is better), a factory for the networks, and optionally the
task's own evaluation of a trained network and the paper's numbers for it.  Every task
module in :mod:`cntrain.tasks` builds one (``griewank.task()``, ``ik.task(chain)``, ...),
and a user's own problem is one call::

    task = cntrain.Task("arm", sample=sample, critic=critic,
                        make_network=lambda: cntrain.mlp(2, [64, 64], 2))
    result = task.trainer(seed=0).fit(task.sample, max_steps=3000, val_inputs=task.inputs(1000, 1))
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from ..core.trainer import CollaborativeTrainer

__all__ = ["Task", "Sampler", "CriticFn", "Evaluate"]

Sampler = Callable[[int, torch.Generator], Tensor]
"""``sample(batch_size, generator) -> x: [B, in]``, drawn with the generator only (seeded)."""
CriticFn = Callable[[Tensor, Tensor], Tensor]
"""``critic(x: [B, in], y: [N, B, out]) -> scores: [N, B]``, higher is better; never differentiated."""
Evaluate = Callable[[nn.Module], dict[str, float]]
"""``evaluate(network) -> {metric: value}``: the task's own test of one trained network."""


@dataclass(frozen=True)
class Task:
    """A CNT problem: sampler, critic, network factory, evaluation, the paper's numbers."""

    name: str
    """Short name (results files, tables)."""
    sample: Sampler
    """Training inputs ``sample(batch_size, generator) -> [B, in]``."""
    critic: CriticFn
    """``critic(x: [B, in], y: [N, B, out]) -> [N, B]``, higher is better (Eq. 1-3 rank by it)."""
    make_network: Callable[[], nn.Module]
    """A fresh, randomly initialised network ``[B, in] -> [B, out]`` per call."""
    evaluate: Evaluate | None = None
    """The task's own test metrics of one network (a test set, closed-loop episodes...); None: none."""
    paper: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    """The paper's figures for this task, row -> {"mean", "std", ...} (empty for a user's task)."""

    def inputs(self, n: int, seed: int) -> Tensor:
        """``n`` inputs ``[n, in]`` from the sampler with their own seed (validation or test sets)."""
        return self.sample(n, torch.Generator().manual_seed(seed))

    def trainer(self, **kwargs: Any) -> CollaborativeTrainer:
        """A :class:`~cntrain.CollaborativeTrainer` on this task's networks and critic; ``kwargs``
        are the trainer's own (``n_networks``, ``lr``, ``batch_size``, ``seed``, ...)."""
        return CollaborativeTrainer(self.make_network, self.critic, **kwargs)
