"""Records of a training run: the evaluation history, the mutable training state
(what checkpoints store besides parameters, optimiser and RNGs) and the result."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["History", "FitResult", "TrainState"]


@dataclass
class History:
    """The evaluation record of a run: one row per evaluation (every ``eval_every`` steps and at
    the end), each list in step order."""

    step: list[int] = field(default_factory=list)
    """Training steps taken at each evaluation."""
    samples: list[int] = field(default_factory=list)
    """Training inputs seen at each evaluation (``step * batch_size``)."""
    train_loss: list[list[float]] = field(default_factory=list)
    """``[evals][N]``: each network's CNT loss (Eq. 1-3), averaged over the steps since the previous
    evaluation."""
    val_score: list[list[float]] = field(default_factory=list)
    """``[evals][N]``: each network's validation score (mean critic score on ``val_inputs``, or
    ``val_score(networks)``), higher is better."""
    lr: list[float] = field(default_factory=list)
    """Adam's learning rate at each evaluation."""
    wall_s: list[float] = field(default_factory=list)
    """Seconds of training at each evaluation (restored runs included)."""

    def append(self, step: int, samples: int, train_loss: list[float], val_score: list[float], lr: float,
               wall_s: float) -> None:
        """Add one evaluation row."""
        self.step.append(step)
        self.samples.append(samples)
        self.train_loss.append(train_loss)
        self.val_score.append(val_score)
        self.lr.append(lr)
        self.wall_s.append(wall_s)

    def to_dict(self) -> dict[str, Any]:
        """The record as plain lists (JSON-ready)."""
        return asdict(self)


@dataclass
class FitResult:
    """What :meth:`cntrain.CollaborativeTrainer.fit` returns."""

    networks: list[nn.Module]
    """All N trained networks, each at the parameters of its best validation score (eval mode)."""
    chosen: int
    """Index of the network kept for inference (``selection``: random as in the paper, or best)."""
    network: nn.Module
    """The inference module: ``networks[chosen]``, or their output average for
    ``selection="ensemble"``."""
    history: History
    """The evaluation record (steps, train losses, validation scores, learning rate, time)."""
    best_val: list[float]
    """``[N]``: each network's best validation score."""
    stop_reason: str
    """Why training stopped: max_steps | patience | max_time | callback (``on_eval`` returned True)
    | interrupted (Ctrl-C) | restored (:meth:`~cntrain.CollaborativeTrainer.kept` without training)."""
    steps: int
    """Training steps taken (restored runs included)."""
    samples_seen: int
    """Training inputs seen (``steps * batch_size``)."""
    wall_s: float
    """Seconds of training (restored runs included)."""
    collapses: list[dict[str, float]]
    """Networks that lost most of their gains: ``{"step", "network", "best", "current"}`` per event."""
    nonfinite_scores: int
    """Critic scores that were NaN/inf, in training and validation (under ``nonfinite="worst"``
    ranked last in training, and in validation counted as the worst finite score of that
    evaluation)."""


@dataclass
class TrainState:
    """Everything that changes while training, apart from parameters, optimiser and
    RNGs; checkpoints store it whole."""

    step: int
    history: History
    best_val: list[float]  # [N] best validation score of each network
    first_val: list[float] | None  # [N] first validation scores (collapse reference)
    best_params: dict[str, Tensor]  # stacked parameters at each network's best score
    best_mean: float  # best mean validation score (plateau rule)
    bad_evals: int  # evaluations since best_mean improved
    collapses: list[dict[str, float]]
    collapsed: list[bool]
    low_evals: list[int]  # consecutive evaluations below the collapse threshold
    loss_sum: Tensor  # [N] train loss summed since the last evaluation
    loss_count: int
    nonfinite_count: int
    data_perm: Tensor | None  # fixed-dataset epoch order and position
    data_pos: int
    wall_s: float

    @classmethod
    def initial(cls, n: int, params: dict[str, Tensor]) -> TrainState:
        """The state before the first step: ``params`` (a stacked snapshot) as the kept parameters."""
        return cls(step=0, history=History(), best_val=[-math.inf] * n, first_val=None, best_params=params,
                   best_mean=-math.inf, bad_evals=0, collapses=[], collapsed=[False] * n, low_evals=[0] * n,
                   loss_sum=torch.zeros(n), loss_count=0, nonfinite_count=0, data_perm=None, data_pos=0,
                   wall_s=0.0)

    def record(self, scores: list[float], current: dict[str, Tensor], collapse_fraction: float
               ) -> list[dict[str, float]]:
        """Book one evaluation's ``scores [N]`` of the parameters ``current`` (stacked): keep each
        network's parameters at its best score, update the plateau counter, and return the new
        collapse events.

        A network collapses when its score falls below its best by more than ``collapse_fraction``
        of ``max(gain since the first evaluation, |best|)`` on two evaluations in a row (one noisy
        dip is not a collapse; nor is noise after a tiny gain).  The first evaluation's parameters
        are kept whatever their scores, so a network is always kept from some evaluation."""
        first = self.first_val is None
        scores = [s if s == s else -math.inf for s in scores]  # NaN (a val_score hook's): the worst
        if self.first_val is None:
            self.first_val = list(scores)
        events: list[dict[str, float]] = []
        for i, s in enumerate(scores):
            if s > self.best_val[i] or first:  # the first evaluation is always kept, even at -inf
                self.best_val[i] = s
                for k, v in current.items():
                    self.best_params[k][i] = v[i].detach()
            scale = max(self.best_val[i] - self.first_val[i], abs(self.best_val[i]))
            low = scale > 0 and self.best_val[i] - s > collapse_fraction * scale
            self.low_evals[i] = self.low_evals[i] + 1 if low else 0
            if self.low_evals[i] >= 2 and not self.collapsed[i]:
                self.collapsed[i] = True
                events.append({"step": float(self.step), "network": float(i), "best": self.best_val[i],
                               "current": s})
        self.collapses += events
        mean = sum(scores) / len(scores)
        if mean > self.best_mean or (first and mean == -math.inf):
            self.best_mean, self.bad_evals = mean, 0
        else:
            self.bad_evals += 1
        return events

    def to_dict(self) -> dict[str, Any]:
        """Every field, the history as plain lists (what a checkpoint stores)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["history"] = self.history.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainState:
        """The state :meth:`to_dict` wrote."""
        return cls(**{**d, "history": History(**d["history"])})
