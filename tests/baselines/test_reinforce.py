"""REINFORCE with a Gaussian head and a learned baseline (cntrain.baselines.reinforce)."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor, nn

from cntrain.baselines.reinforce import ReinforceSettings, train_reinforce
from cntrain.compare_core import val_error
from cntrain.nets import mlp

W = torch.tensor([[1.5], [-2.0]])


def sample(batch_size: int, generator: torch.Generator) -> Tensor:
    return torch.rand(batch_size, 2, generator=generator) * 2 - 1


def critic(x: Tensor, y: Tensor) -> Tensor:
    return -((x @ W).unsqueeze(0) - y).abs().squeeze(-1)


X_VAL = sample(500, torch.Generator().manual_seed(1))


def score(net: nn.Module) -> float:
    return val_error(critic, net, X_VAL)


def test_reinforce_improves_and_counts_one_evaluation_per_input() -> None:
    settings = ReinforceSettings(lr=3e-3, std_init=0.3, batch=64)
    run = train_reinforce(lambda: mlp(2, [16], 1), sample, critic, budget=64 * 200 + 10, settings=settings,
                          seed=0, score=score, points=4)
    assert run.evals == 64 * 200
    start = run.curve[0][2]
    # measured (seed 0): start 1.12, end 0.081
    assert score(run.network) < 0.3 * start, (start, score(run.network))


def test_bad_settings_raise() -> None:
    with pytest.raises(ValueError, match="REINFORCE settings"):
        train_reinforce(lambda: mlp(2, [4], 1), sample, critic, budget=100,
                        settings=ReinforceSettings(std_init=0.0), seed=0, score=score)
