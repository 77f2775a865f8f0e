import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_planar_arm_example_learns() -> None:
    assert _load("planar_arm").main(steps=1500) < 0.06  # arm reach 1.7; an untrained net is off by ~1


def test_pendulum_example_improves_the_critic_and_runs_the_25_5_protocol() -> None:
    example = _load("pendulum")
    result = example.train(1500)
    first, best = result.history.val_score[0], result.best_val
    assert all(b > f + 3.0 for b, f in zip(best, first, strict=True))  # mean 25-step return, higher is better
    ret = example.episode_return(result.network, seed=10_000)
    assert -200 * 16.3 <= ret <= 0.0  # 200 steps, each reward in [-16.3, 0]


@pytest.mark.slow
def test_pendulum_example_reaches_the_design_ceiling() -> None:
    """60k steps (about 3 minutes): the best network within 20% of the -140 ceiling of the 25/5 design.

    The example keeps networks by the 25-step critic, a poor guide to closed-loop quality, so the
    other networks' returns swing with the seed and float rounding (measured: -156.3 / -233.3 / -161.3
    today, -144.4 / -144.9 / -136.3 before the compiled critic; docs/pendulum.md, ablation)."""
    means = _load("pendulum").main(60_000)
    assert max(means) <= 0.0 and max(means) >= -168.0
