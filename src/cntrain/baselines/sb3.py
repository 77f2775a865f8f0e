"""Stable-Baselines3 baselines for the pendulum (paper Section 4.3, Tables 4-5).

DDPG (the paper's baseline), TD3 and SAC, with the rl-baselines3-zoo
hyperparameters for ``Pendulum-v1`` (``hyperparams/{ddpg,td3,sac}.yml``): 20,000
environment steps each.  ``train_sb3`` returns the model and its training wall
time; ``sb3_planner`` turns a model into a ``pendulum.Planner`` (one deterministic
torque per query, so it is run with ``apply=1``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

from ..tasks.pendulum import Planner

__all__ = ["ALGOS", "ZOO", "train_sb3", "load_sb3", "sb3_planner"]

Algo = Literal["ddpg", "td3", "sac"]
ALGOS: dict[str, type[BaseAlgorithm]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}

_OFF_POLICY = {
    "gamma": 0.98,
    "buffer_size": 200_000,
    "learning_starts": 10_000,
    "gradient_steps": 1,
    "train_freq": 1,
    "learning_rate": 1e-3,
    "policy_kwargs": {"net_arch": [400, 300]},
}
ZOO: dict[str, dict[str, Any]] = {
    # rl-baselines3-zoo, Pendulum-v1: DDPG and TD3 share these; both use Gaussian action noise 0.1.
    "ddpg": {"n_timesteps": 20_000, "noise_std": 0.1, **_OFF_POLICY},
    "td3": {"n_timesteps": 20_000, "noise_std": 0.1, **_OFF_POLICY},
    "sac": {"n_timesteps": 20_000, "learning_rate": 1e-3},
}


class _Every(BaseCallback):
    """Calls ``fn(model, steps)`` every ``every`` environment steps; stops when it returns True."""

    def __init__(self, every: int, fn: Callable[[BaseAlgorithm, int], bool]) -> None:
        super().__init__()
        self.every, self.fn = every, fn

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every:
            return True
        return not self.fn(self.model, self.num_timesteps)


def train_sb3(
    algo: Algo,
    seed: int = 0,
    steps: int | None = None,
    save: Path | None = None,
    callback: tuple[int, Callable[[BaseAlgorithm, int], bool]] | None = None,
    env_id: str = "Pendulum-v1",
    hyperparameters: dict[str, Any] | None = None,
) -> tuple[BaseAlgorithm, float]:
    """Train ``algo`` on ``env_id`` with ``hyperparameters`` (default: the zoo's for
    ``Pendulum-v1``, :data:`ZOO`); returns (model, wall s).

    ``steps`` overrides the hyperparameters' ``n_timesteps``; ``noise_std`` among them is Gaussian
    action noise on every action dimension.  ``callback = (every, fn)`` runs ``fn(model,
    steps)`` during training (its own time is included in the wall time; the caller
    subtracts it when it matters) and stops training when ``fn`` returns True."""
    if algo not in ALGOS:
        raise ValueError(f"unknown SB3 algorithm {algo!r}; choose from {sorted(ALGOS)}")
    hp = dict(ZOO[algo] if hyperparameters is None else hyperparameters)
    total = int(steps if steps is not None else hp.pop("n_timesteps"))
    hp.pop("n_timesteps", None)
    env = gym.make(env_id)
    noise_std = hp.pop("noise_std", None)
    if noise_std is not None:
        dims = int(np.prod(env.action_space.shape or (1,)))
        hp["action_noise"] = NormalActionNoise(np.zeros(dims), noise_std * np.ones(dims))
    model = ALGOS[algo]("MlpPolicy", env, seed=seed, verbose=0, device="cpu", **hp)
    start = time.perf_counter()
    model.learn(total_timesteps=total, callback=_Every(*callback) if callback else None)
    wall = time.perf_counter() - start
    if save is not None:
        model.save(save)
    env.close()
    return model, wall


def load_sb3(path: Path, trust: bool = False) -> BaseAlgorithm:
    """Load a saved SB3 model (``.zip``); the algorithm is read from the file name or tried in turn.

    SB3 files hold cloudpickle data, which runs code when loaded: ``trust=True`` (``--trust`` on the
    command line) says the file comes from a source you trust; without it nothing is read."""
    if not trust:
        raise ValueError(f"SB3 model {path} is cloudpickle data, which runs code when loaded; load it only "
                         "from a source you trust, with trust=True (--trust)")
    if not path.is_file():
        raise FileNotFoundError(f"SB3 model {path} not found")
    names = [a for a in ALGOS if a in path.stem.lower()] or list(ALGOS)
    errors = []
    for name in names:
        try:
            return ALGOS[name].load(path, device="cpu")
        except Exception as exc:  # noqa: BLE001 - report every attempt below
            errors.append(f"{name}: {exc}")
    raise ValueError(f"{path} is not a loadable SB3 DDPG/TD3/SAC model ({'; '.join(errors)})")


def sb3_planner(model: BaseAlgorithm) -> Planner:
    """Deterministic SB3 actions as a one-step planner: ``[E, 3] -> [E, 1]``."""

    def plan(obs: np.ndarray, t: int) -> np.ndarray:
        del t
        action, _ = model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32).reshape(len(obs), 1)

    return plan
