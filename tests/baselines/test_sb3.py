from pathlib import Path

import numpy as np
import pytest

from cntrain.baselines.sb3 import ZOO, load_sb3, sb3_planner, train_sb3


def test_zoo_hyperparameters_for_pendulum() -> None:
    assert ZOO["ddpg"]["n_timesteps"] == 20_000 and ZOO["ddpg"]["learning_starts"] == 10_000
    assert ZOO["ddpg"]["policy_kwargs"] == {"net_arch": [400, 300]} and ZOO["ddpg"]["gamma"] == 0.98
    assert ZOO["sac"] == {"n_timesteps": 20_000, "learning_rate": 1e-3}


def test_train_save_load_round_trip(tmp_path: Path) -> None:
    seen: list[int] = []
    model, wall = train_sb3(
        "ddpg",
        seed=0,
        steps=300,
        save=tmp_path / "ddpg.zip",
        callback=(100, lambda m, s: seen.append(s) is not None),
    )
    assert wall > 0 and seen == [100, 200, 300]
    obs = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -3.0]], dtype=np.float32)
    again = load_sb3(tmp_path / "ddpg.zip", trust=True)
    np.testing.assert_allclose(sb3_planner(model)(obs, 0), sb3_planner(again)(obs, 0))
    assert sb3_planner(model)(obs, 0).shape == (2, 1)


def test_callback_can_stop_training() -> None:
    seen: list[int] = []

    def stop_at_200(model: object, steps: int) -> bool:
        seen.append(steps)
        return steps >= 200

    train_sb3("td3", seed=0, steps=1000, callback=(100, stop_at_200))
    assert seen == [100, 200]


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown SB3 algorithm"):
        train_sb3("ppo", steps=10)  # type: ignore[arg-type]
    with pytest.raises(FileNotFoundError, match="not found"):
        load_sb3(tmp_path / "missing.zip", trust=True)
    (tmp_path / "junk.zip").write_text("not a model")
    with pytest.raises(ValueError, match="not a loadable SB3"):
        load_sb3(tmp_path / "junk.zip", trust=True)
    with pytest.raises(ValueError, match="--trust"):  # without trust nothing is read
        load_sb3(tmp_path / "junk.zip")
