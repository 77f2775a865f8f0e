"""REINFORCE with a Gaussian head and a learned baseline (cntrain.baselines.reinforce)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor, nn

from cntrain.baselines.reinforce import ReinforceSettings, train_reinforce
from cntrain.compare_core import val_error
from cntrain.core import lr_at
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


def test_cosine_rate_falls_from_lr_to_lr_final_once_per_step(monkeypatch: pytest.MonkeyPatch) -> None:
    import cntrain.baselines.reinforce as reinforce

    rates: list[float] = []
    original = lr_at

    def spy(step: int, total: int, lr: float, schedule: str, lr_final: float, warmup: int) -> float:
        rates.append(original(step, total, lr, schedule, lr_final, warmup))  # type: ignore[arg-type]
        return rates[-1]

    monkeypatch.setattr(reinforce, "lr_at", spy)
    settings = ReinforceSettings(lr=3e-3, std_init=0.3, batch=64, lr_final=1e-4)
    train_reinforce(lambda: mlp(2, [8], 1), sample, critic, budget=64 * 50, settings=settings, seed=0,
                    score=score, points=2)
    assert len(rates) == 50 and rates[0] == pytest.approx(3e-3)
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))
    assert rates[-1] == pytest.approx(1e-4 + 0.5 * 2.9e-3 * (1 + math.cos(math.pi * 49 / 50)))  # step 49


def test_cosine_to_the_same_rate_is_the_constant_rate() -> None:
    runs = [train_reinforce(lambda: mlp(2, [8], 1), sample, critic, budget=64 * 30,
                            settings=ReinforceSettings(lr=3e-3, std_init=0.3, batch=64, lr_final=final),
                            seed=0, score=score, points=2) for final in (None, 3e-3)]
    for a, b in zip(runs[0].network.parameters(), runs[1].network.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("lr_final", [0.0, float("nan"), float("inf")])
def test_bad_final_rate_raises(lr_final: float) -> None:
    with pytest.raises(ValueError, match="REINFORCE settings"):
        train_reinforce(lambda: mlp(2, [4], 1), sample, critic, budget=100,
                        settings=ReinforceSettings(lr_final=lr_final), seed=0, score=score)
