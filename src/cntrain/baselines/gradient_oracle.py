"""Gradient oracle (beyond the paper): the CNT network trained by backprop through
a differentiable critic.

Where the score is differentiable (the pendulum's batched dynamics, a kinematic
chain), maximising it directly shows how close ranking-only training (Eq. 1-3)
gets to full gradient information.  Same architecture, optimiser, schedule and
sampler as CNT; the loss is ``-mean(objective(x, g(x)))``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from torch import Tensor, nn

from ..core.trainer import Sampler, Schedule
from .supervised import SupervisedResult, train_supervised

__all__ = ["train_gradient_oracle"]


def train_gradient_oracle(
    model: Callable[[], nn.Module],
    inputs: Sampler,
    objective: Callable[[Tensor, Tensor], Tensor],
    *,
    max_steps: int,
    val_inputs: Tensor,
    lr: float = 1e-3,
    batch_size: int = 256,
    seed: int = 0,
    lr_schedule: Schedule = "constant",
    lr_final: float = 0.0,
    eval_every: int = 250,
    patience: int | None = None,
    quiet: bool = False,
    log_dir: str | Path | None = None,
) -> SupervisedResult:
    """Maximise ``objective(x [B, in], y [B, out]) -> [B]`` (differentiable, higher is
    better) by gradient ascent.  Validation scores ``objective`` on ``val_inputs``
    through the critic protocol (``y: [1, M, out]``)."""

    def critic(x: Tensor, y: Tensor) -> Tensor:  # [M, in], [1, M, out] -> [1, M]
        return objective(x, y[0]).unsqueeze(0)

    return train_supervised(
        model,
        inputs,
        None,
        critic,
        objective=lambda x, y: -objective(x, y).mean(),
        max_steps=max_steps,
        val_inputs=val_inputs,
        lr=lr,
        batch_size=batch_size,
        seed=seed,
        lr_schedule=lr_schedule,
        lr_final=lr_final,
        eval_every=eval_every,
        patience=patience,
        quiet=quiet,
        log_dir=log_dir,
        desc="oracle",
    )
