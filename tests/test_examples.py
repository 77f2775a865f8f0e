import importlib.util
from pathlib import Path
from types import ModuleType

import pytest
import torch

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_planar_arm_example_learns() -> None:
    """Measured 0.0307 after 1500 steps (seed 0; untrained networks: 2.0-2.3, arm length 1.7)."""
    example = _load("planar_arm")
    x_val = example.TASK.inputs(1000, seed=1)
    torch.manual_seed(0)
    untrained = example.reach_error(example.TASK.make_network(), x_val)
    trained = example.main(steps=1500)
    assert trained < 0.04
    assert trained < untrained / 20


def test_pendulum_example_improves_the_critic_and_runs_the_25_5_protocol() -> None:
    example = _load("pendulum")
    result = example.train(1500)
    first, best = result.history.val_score[0], result.best_val
    assert all(b > f + 3.0 for b, f in zip(best, first, strict=True))  # mean 25-step return, higher is better
    # the 25/5 protocol in gymnasium: one 200-step episode queries the network 200 / 5 = 40 times
    calls: list[int] = []

    class Counting(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            calls.append(len(x))
            out: torch.Tensor = result.network(x)
            return out

    ret = example.episode_return(Counting(), seed=10_000)
    assert len(calls) == 40
    assert ret == example.episode_return(result.network, seed=10_000)  # deterministic, same episode


@pytest.mark.slow
def test_pendulum_example_reaches_the_design_ceiling() -> None:
    """60k steps (about 3 minutes): the best network within 20% of the -140 ceiling of the 25/5 design.

    The example keeps networks by the 25-step critic, a poor guide to closed-loop quality, so the
    other networks' returns swing with the seed and float rounding (measured: -156.3 / -233.3 / -161.3
    today, -144.4 / -144.9 / -136.3 before the compiled critic; docs/pendulum.md, ablation)."""
    means = _load("pendulum").main(60_000)
    assert max(means) >= -168.0
