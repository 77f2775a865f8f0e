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
    """One row per evaluation; ``train_loss`` is the mean since the previous one."""

    step: list[int] = field(default_factory=list)
    samples: list[int] = field(default_factory=list)
    train_loss: list[list[float]] = field(default_factory=list)  # [evals][N]
    val_score: list[list[float]] = field(default_factory=list)  # [evals][N]
    lr: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)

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
        return asdict(self)


@dataclass
class FitResult:
    networks: list[nn.Module]  # all N, each at its best validation score
    chosen: int  # index of the network kept for inference
    network: nn.Module  # the inference module (networks[chosen], or an average)
    history: History
    best_val: list[float]  # [N]
    stop_reason: str  # max_steps | patience | max_time | interrupted
    steps: int
    samples_seen: int
    wall_s: float
    collapses: list[dict[str, float]]  # events where a network lost most of its gains
    nonfinite_scores: int  # critic entries ranked last under nonfinite="worst"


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
        return cls(step=0, history=History(), best_val=[-math.inf] * n, first_val=None, best_params=params,
                   best_mean=-math.inf, bad_evals=0, collapses=[], collapsed=[False] * n, low_evals=[0] * n,
                   loss_sum=torch.zeros(n), loss_count=0, nonfinite_count=0, data_perm=None, data_pos=0,
                   wall_s=0.0)

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["history"] = self.history.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainState:
        return cls(**{**d, "history": History(**d["history"])})
