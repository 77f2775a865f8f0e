"""Ranking losses of Collaborative Network Training (paper Section 3, Eq. 1-3).

Everything here is a pure function of tensors: no modules, no state.

Conventions (used throughout the package):

* ``y: [N, B, D]`` holds the outputs of the N networks for the same B inputs.
* ``scores: [N, B]`` holds the critic's score of every output; higher is better.
* Per sample, networks are ranked by score.  Ties are broken by network index:
  the lower index ranks higher (a stable descending sort).  ``-inf`` scores
  (non-finite entries sent to the back, see :mod:`cntrain.core.critic`) rank last.

Per sample, with ``w_1`` the best and ``w_N`` the worst network:

* the best network gets no loss;
* the network at rank k (2 <= k < N) is pulled toward the network at rank k-1
  (Eq. 2);
* the worst network is pulled toward its reflection past the best,
  ``y_best + (y_best - y_worst)`` (Eq. 3).  With N = 2 the second network is also
  the worst, so Eq. 3 applies to it.

The loss of one sample is the mean absolute difference over the D outputs (Eq. 1);
a network's loss is the mean over the batch, counting rows where it is the best
as zero.  Targets are detached: a network receives gradient only from its own
output.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

__all__ = ["rank_order", "ranks", "cnt_targets", "cnt_losses", "Distance"]

Distance = Literal["l1", "l2"]
"""Per-sample distance to the target: l1 = mean absolute difference (Eq. 1, the paper);
l2 = mean squared difference (beyond the paper: the pull shrinks as the networks agree)."""


def _check(y: Tensor, scores: Tensor) -> None:
    if y.dim() != 3:
        raise ValueError(f"y must have shape [N, B, D], got {tuple(y.shape)}")
    if scores.shape != y.shape[:2]:
        raise ValueError(
            f"scores must have shape [N, B] = {tuple(y.shape[:2])} to match y, "
            f"got {tuple(scores.shape)}"
        )
    if y.shape[0] < 2:
        raise ValueError(f"ranking needs at least 2 networks, got N={y.shape[0]}")


def rank_order(scores: Tensor) -> Tensor:
    """Network index at each rank: ``order[k, b]`` is the network ranked k-th
    (0 = best) on sample b.  ``scores: [N, B] -> order: [N, B]`` (int64).

    Stable descending sort, so ties go to the lower network index.
    """
    return torch.sort(scores, dim=0, descending=True, stable=True).indices


def ranks(scores: Tensor) -> Tensor:
    """Rank of each network on each sample (0 = best): ``[N, B] -> [N, B]``."""
    order = rank_order(scores)
    positions = torch.arange(scores.shape[0], device=scores.device).unsqueeze(1)
    return torch.empty_like(order).scatter_(0, order, positions.expand_as(order))


def cnt_targets(y: Tensor, scores: Tensor) -> tuple[Tensor, Tensor]:
    """Targets of Eq. 2-3 for every network and sample.

    ``y: [N, B, D]``, ``scores: [N, B]`` -> ``(targets: [N, B, D], active: [N, B])``.
    ``targets`` is detached; ``active`` is False where the network is the best
    (its target there is its own output and it gets no loss).
    """
    _check(y, scores)
    n = y.shape[0]
    y = y.detach()
    order = rank_order(scores)  # [N, B]
    index = order.unsqueeze(-1).expand_as(y)
    y_sorted = torch.gather(y, 0, index)  # [N, B, D], rank-major
    best = y_sorted[:1]
    t_sorted = torch.cat(
        [
            best,  # rank 1: unused, masked out below
            y_sorted[: n - 2],  # ranks 2..N-1 follow the rank above (Eq. 2)
            2.0 * best - y_sorted[n - 1 :],  # rank N: reflection (Eq. 3)
        ],
        dim=0,
    )
    targets = torch.empty_like(y).scatter_(0, index, t_sorted)
    active = order.new_ones(order.shape, dtype=torch.bool)
    active.scatter_(0, order[:1], False)
    return targets, active


def cnt_losses(y: Tensor, scores: Tensor, distance: Distance = "l1", scored: Tensor | None = None) -> Tensor:
    """Per-network CNT losses (Eq. 1-3): ``y: [N, B, D]``, ``scores: [N, B] -> [N]``.

    ``loss[n] = mean_b( active[n, b] * mean_d |y[n, b, d] - target[n, b, d]| )`` (Eq. 1);
    ``distance="l2"`` squares the difference instead (beyond the paper).
    ``scored: [N, B, D]`` (beyond the paper): the outputs the critic actually scored when
    they differ from ``y`` (e.g. ``y`` plus exploration noise); the targets of Eq. 2-3 are
    then built from them, and ``y`` is pulled toward those.  Default: ``y`` itself.
    Differentiable w.r.t. ``y`` only; ``loss[n]`` depends on ``y[n]`` alone.
    """
    if distance not in ("l1", "l2"):
        raise ValueError(f"distance must be 'l1' (paper, Eq. 1) or 'l2', got {distance!r}")
    if scored is not None and scored.shape != y.shape:
        raise ValueError(f"scored must have the shape of y {tuple(y.shape)}, got {tuple(scored.shape)}")
    targets, active = cnt_targets(y if scored is None else scored, scores)
    diff = y - targets
    per_sample = (diff.abs() if distance == "l1" else diff.square()).mean(dim=-1)  # [N, B]
    return (per_sample * active).mean(dim=1)
