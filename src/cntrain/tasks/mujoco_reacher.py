"""Gymnasium's ``Reacher-v5`` for the MuJoCo critic (beyond the paper; extra ``mujoco``).

The model is gymnasium's own ``reacher.xml`` (a 2-link planar arm, RK4, 0.01 s physics step, two
motors with ``ctrlrange`` [-1, 1]; the target is the body on two slide joints ``qpos[2:4]``).  One
env step holds a control for ``FRAME_SKIP`` = 2 physics steps; an episode is 50 steps.  As in
``ReacherEnv`` (``reward_dist_weight = reward_control_weight = 1``)::

    reward = -|fingertip - target| - |u|^2          # fingertip after the step
    obs    = (cos q0, cos q1, sin q0, sin q1, q2, q3, qd0, qd1, (fingertip - target)_xy)

The observation holds the whole state (the target's joints never move: ``qd2 = qd3 = 0``; time does
not enter the dynamics), so :func:`state_from_obs` rebuilds the full physics state the critic rolls
out, and the network maps the real env's observation to its plan.  The fingertip here is the exact
forward kinematics of the state after the step; gymnasium reads ``data.xpos`` after ``mj_step``,
which RK4 leaves at its last stage, off by ~1e-6 m (the tests bound it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .._extras import require_extra
from .mujoco import MujocoCritic

__all__ = ["ENV_ID", "FRAME_SKIP", "EPISODE_STEPS", "OBS_DIM", "OBS_SCALE", "Planner", "model_path",
           "load_model", "fingertip", "observe", "state_from_obs", "reward", "sample_states", "sampler",
           "distance_value", "make_critic", "network_planner", "reset_states", "simulate_episodes",
           "episode_val_score", "run_episodes"]

ENV_ID = "Reacher-v5"
FRAME_SKIP = 2
"""Physics steps per env step (``ReacherEnv``'s default)."""
EPISODE_STEPS = 50
"""Steps of an episode (the registered ``max_episode_steps``)."""
OBS_DIM = 10
LINKS = (0.1, 0.11)
"""Upper-arm length and the fingertip's offset along the forearm (m), from reacher.xml."""
OBS_SCALE = (1.0, 1.0, 1.0, 1.0, 5.0, 5.0, 0.1, 0.1, 5.0, 5.0)
"""Fixed input scaling of the policy (positions in units of 0.2 m, speeds of 10 rad/s)."""
_T, _Q, _V = 0, slice(1, 5), slice(5, 9)  # time, qpos, qvel in the full physics state [9]

Planner = Callable[[np.ndarray, int], np.ndarray]
"""A test-time controller: (observations ``[E, 10]``, step t) -> planned controls ``[E, K * 2]``."""


def model_path() -> Path:
    """gymnasium's ``reacher.xml``, the model ``Reacher-v5`` steps."""
    envs = require_extra("gymnasium.envs.mujoco", "mujoco", "the Reacher task")
    return Path(str(envs.__file__)).parent / "assets" / "reacher.xml"


def load_model() -> Any:
    """``mujoco.MjModel`` of ``Reacher-v5`` (:func:`model_path`)."""
    mj = require_extra("mujoco", "mujoco", "the Reacher task")
    return mj.MjModel.from_xml_path(str(model_path()))


def fingertip(qpos: np.ndarray) -> np.ndarray:
    """``qpos: [..., 4] -> [..., 2]``: the fingertip's x, y (forward kinematics of the two links)."""
    a, b = qpos[..., 0], qpos[..., 0] + qpos[..., 1]
    return np.stack([LINKS[0] * np.cos(a) + LINKS[1] * np.cos(b),
                     LINKS[0] * np.sin(a) + LINKS[1] * np.sin(b)], axis=-1)


def observe(states: np.ndarray) -> np.ndarray:
    """Full physics states ``[..., 9]`` -> ``Reacher-v5`` observations ``[..., 10]``."""
    q, v = states[..., _Q], states[..., _V]
    return np.concatenate([np.cos(q[..., :2]), np.sin(q[..., :2]), q[..., 2:4], v[..., :2],
                           fingertip(q) - q[..., 2:4]], axis=-1)


def state_from_obs(obs: np.ndarray) -> np.ndarray:
    """Observations ``[B, 10]`` -> full physics states ``[B, 9]`` (time 0, the target at rest)."""
    o = np.asarray(obs, dtype=np.float64)
    s = np.zeros((*o.shape[:-1], 9))
    s[..., 1] = np.arctan2(o[..., 2], o[..., 0])
    s[..., 2] = np.arctan2(o[..., 3], o[..., 1])
    s[..., 3:5] = o[..., 4:6]
    s[..., 5:7] = o[..., 6:8]
    return s


def reward(states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """``ReacherEnv``'s reward: ``states [M, K, 9]`` (after each step), ``controls [M, K, 2]`` ->
    ``[M, K]``."""
    q = states[..., _Q]
    dist = np.linalg.norm(fingertip(q) - q[..., 2:4], axis=-1)
    out: np.ndarray = -dist - np.square(controls).sum(-1)
    return out


def sample_states(batch_size: int, generator: torch.Generator, reset_fraction: float = 0.5,
                  speed: float = 10.0) -> np.ndarray:
    """Full physics states ``[B, 9]``: the target as ``ReacherEnv.reset`` draws it (uniform in the disk
    of radius 0.2); a ``reset_fraction`` of the arms as reset draws them (``q ~ U(-0.1, 0.1)``, ``qd ~
    U(-0.005, 0.005)``), the others anywhere the closed loop goes (``q0 ~ U(-pi, pi)``, ``q1 ~ U(-3, 3)``
    (the joint's range), ``qd ~ U(-speed, speed)``).  Drawn with ``generator`` only."""
    u = torch.rand(batch_size, 8, generator=generator, dtype=torch.float64).numpy() * 2 - 1
    r = 0.2 * np.sqrt((u[:, 6] + 1) / 2)  # uniform in the disk (reset's rejection sampling, in closed form)
    phi = math.pi * u[:, 7]
    reset = (u[:, 5] + 1) / 2 < reset_fraction
    s = np.zeros((batch_size, 9))
    s[:, 1] = np.where(reset, 0.1 * u[:, 0], math.pi * u[:, 0])
    s[:, 2] = np.where(reset, 0.1 * u[:, 1], 3.0 * u[:, 1])
    s[:, 3], s[:, 4] = r * np.cos(phi), r * np.sin(phi)
    s[:, 5] = np.where(reset, 0.005 * u[:, 2], speed * u[:, 2])
    s[:, 6] = np.where(reset, 0.005 * u[:, 3], speed * u[:, 3])
    return s


def sampler(reset_fraction: float = 0.5, speed: float = 10.0) -> Callable[[int, torch.Generator], Tensor]:
    """The CNT sampler: observations ``[B, 10]`` (float32) of :func:`sample_states`."""
    if not 0 <= reset_fraction <= 1 or not speed >= 0:
        raise ValueError(f"sampler: reset_fraction must be in [0, 1] ({reset_fraction}) and speed >= 0 "
                         f"({speed})")

    def sample(batch_size: int, generator: torch.Generator) -> Tensor:
        return torch.as_tensor(observe(sample_states(batch_size, generator, reset_fraction, speed)),
                               dtype=torch.float32)

    return sample


def distance_value(weight: float) -> Callable[[np.ndarray], np.ndarray]:
    """A terminal value (beyond the paper): ``-weight * |fingertip - target|`` of the state a plan ends
    in, ``states [M, 9] -> [M]``, as if the arm held there for ``weight`` more steps, so a short plan
    is scored for where it leaves the fingertip, not only for the distances on the way."""
    if not weight >= 0 or not math.isfinite(weight):
        raise ValueError(f"distance_value: weight must be a finite number >= 0, got {weight}")

    def value(states: np.ndarray) -> np.ndarray:
        q = states[..., _Q]
        out: np.ndarray = -weight * np.linalg.norm(fingertip(q) - q[..., 2:4], axis=-1)
        return out

    return value


def make_critic(horizon: int, nthread: int = 1, model: Any = None, terminal_weight: float = 0.0
                ) -> MujocoCritic:
    """The Reacher critic: ``x: [B, 10]`` observations, ``y: [N, B, horizon * 2]`` -> the plans'
    summed ``horizon``-step rewards ``[N, B]`` (``mujoco.rollout``, ``nthread`` threads), plus
    :func:`distance_value` of the end state when ``terminal_weight > 0``."""
    terminal = distance_value(terminal_weight) if terminal_weight > 0 else None
    return MujocoCritic(load_model() if model is None else model, reward, horizon, FRAME_SKIP, nthread,
                        state_of=state_from_obs, terminal=terminal)


def network_planner(net: torch.nn.Module) -> Planner:
    """A torch policy ``[E, 10] -> [E, K * 2]`` as a numpy :data:`Planner`."""

    @torch.no_grad()
    def plan(obs: np.ndarray, t: int) -> np.ndarray:
        del t
        out: np.ndarray = net(torch.as_tensor(obs, dtype=torch.float32)).double().numpy()
        return out

    return plan


def run_episodes(planner: Planner, seeds: Sequence[int], apply: int, batch: int = 100) -> np.ndarray:
    """Returns ``[E]`` of ``planner`` in gymnasium's real ``Reacher-v5``: episode ``e`` starts from
    ``env.reset(seed=seeds[e])``; every ``apply`` steps the planner is asked for a plan from the
    current observations (up to ``batch`` envs in lockstep) and its first ``apply`` controls are
    executed (fewer at the episode's end).  Each env runs to its ``truncated`` flag (50 steps)."""
    gym = require_extra("gymnasium", "mujoco", "Reacher episodes")
    if apply < 1:
        raise ValueError(f"run_episodes: apply must be >= 1, got {apply}")
    returns = np.zeros(len(seeds))
    for start in range(0, len(seeds), batch):
        chunk = [int(s) for s in seeds[start:start + batch]]
        envs = [gym.make(ENV_ID) for _ in chunk]
        obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, chunk, strict=True)])
        done = np.zeros(len(chunk), dtype=bool)
        t = 0
        while not done.all():
            plan = np.asarray(planner(obs, t), dtype=np.float64)
            if plan.ndim != 2 or len(plan) != len(chunk) or plan.shape[1] < 2 * apply or plan.shape[1] % 2:
                raise ValueError(f"planner returned shape {plan.shape}; expected [{len(chunk)}, >= "
                                 f"{2 * apply}] (controls step by step)")
            for k in range(apply):
                for e, env in enumerate(envs):
                    if done[e]:
                        continue
                    obs[e], r, terminated, truncated, _ = env.step(plan[e, 2 * k:2 * k + 2])
                    returns[start + e] += float(r)
                    done[e] = terminated or truncated
                t += 1
        for env in envs:
            env.close()
    return returns


def reset_states(seeds: Sequence[int]) -> np.ndarray:
    """The full physics states ``[E, 9]`` that ``Reacher-v5``'s ``reset(seed=seeds[e])`` starts from."""
    gym = require_extra("gymnasium", "mujoco", "Reacher episodes")
    from .mujoco import get_state

    env = gym.make(ENV_ID)
    out = []
    for s in seeds:
        env.reset(seed=int(s))
        out.append(get_state(env.unwrapped.model, env.unwrapped.data))
    env.close()
    return np.stack(out)


def simulate_episodes(critic: MujocoCritic, planner: Planner, states0: np.ndarray, apply: int,
                      steps: int = EPISODE_STEPS) -> np.ndarray:
    """Closed-loop episodes from ``states0: [E, 9]`` in ``critic``'s model (``mujoco.rollout``, all E
    at once) instead of gymnasium: every ``apply`` steps ``planner`` is asked for a plan from the
    observations and its first ``apply`` controls are played; returns the episode returns ``[E]``."""
    if apply < 1 or steps < 1:
        raise ValueError(f"simulate_episodes: apply ({apply}) and steps ({steps}) must be >= 1")
    s = np.asarray(states0, dtype=np.float64)
    total = np.zeros(len(s))
    for t0 in range(0, steps, apply):
        n = min(apply, steps - t0)
        plan = np.asarray(planner(observe(s), t0), dtype=np.float64).reshape(len(s), -1, critic.nu)[:, :n]
        traj = critic.rollout(s, plan)  # [E, n, 9]
        total += reward(traj, plan).sum(axis=1)
        s = traj[:, -1]
    return total


def episode_val_score(critic: MujocoCritic, states0: np.ndarray, apply: int
                      ) -> Callable[[list[torch.nn.Module]], list[float]]:
    """The trainer's ``val_score``: each network's mean return over simulated closed-loop episodes
    from ``states0: [E, 9]`` (:func:`simulate_episodes`), so every network is kept where it flies best."""

    def score(networks: list[torch.nn.Module]) -> list[float]:
        return [float(simulate_episodes(critic, network_planner(net), states0, apply).mean())
                for net in networks]

    return score
