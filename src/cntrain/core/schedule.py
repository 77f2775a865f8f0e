"""Learning-rate schedules of the trainer and the supervised baselines."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

__all__ = ["LRSchedule", "Schedule", "lr_at"]

Schedule = Literal["constant", "cosine"]
"""constant (the paper) or cosine decay to a final rate."""
LRSchedule = Schedule | Callable[[int], float]
"""A named schedule, or a function ``lr(step) -> float`` of the 0-based step."""


def lr_at(step: int, total: int, lr: float, schedule: LRSchedule, lr_final: float, warmup: int) -> float:
    """Learning rate at ``step`` (0-based) of ``total``: linear warm-up, then constant
    (paper) or cosine decay from ``lr`` to ``lr_final``; a function ``schedule(step)`` instead
    gives the rate itself (no warm-up added)."""
    if callable(schedule):
        return float(schedule(step))
    if warmup > 0 and step < warmup:
        return lr * (step + 1) / warmup
    if schedule == "constant":
        return lr
    span = max(1, total - warmup)
    frac = min(1.0, (step - warmup) / span)
    return lr_final + 0.5 * (lr - lr_final) * (1.0 + math.cos(math.pi * frac))
