"""Inverted pendulum (paper Section 4.3): batched torch dynamics of gymnasium's Pendulum-v1.

State ``(th, thdot)``; observation ``(cos th, sin th, thdot)``.  One step, as in
gymnasium's ``Pendulum-v1`` (verified against it step by step in the tests)::

    u       = clip(u, -max_torque, max_torque)
    reward  = -(angle_normalize(th)^2 + 0.1 * thdot^2 + 0.001 * u^2)   # state before the step
    thdot'  = clip(thdot + (3 g / (2 l) sin th + 3 / (m l^2) u) dt, -max_speed, max_speed)
    th'     = th + thdot' dt

Old gym's ``Pendulum-v0`` advanced the angle with the *unclipped* velocity and
clipped it afterwards (``order="v0"``).  Everything is batched over any leading
shape, so the CNT critic scores ``[N, B]`` action sequences in one call.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

__all__ = ["PendulumDynamics", "angle_normalize", "obs_to_state", "state_to_obs", "step", "rollout",
           "make_critic", "sample_states", "Planner", "run_episodes", "network_planner", "summarize",
           "make_policy", "bound_torques", "reset_states", "simulate_episodes", "visited_states"]


@dataclass(frozen=True)
class PendulumDynamics:
    """Constants of gymnasium's Pendulum-v1."""

    g: float = 10.0
    """Gravity (m/s^2)."""
    m: float = 1.0
    """Mass (kg)."""
    length: float = 1.0
    """Length (m)."""
    dt: float = 0.05
    """Time step (s)."""
    max_speed: float = 8.0
    """Angular velocity limit (rad/s)."""
    max_torque: float = 2.0
    """Torque limit (N m)."""
    order: Literal["v1", "v0"] = "v1"
    """v1: clip the velocity, then advance the angle; v0 (old gym): advance, then clip."""


def angle_normalize(th: Tensor) -> Tensor:
    """Angle wrapped into [-pi, pi)."""
    return torch.remainder(th + math.pi, 2 * math.pi) - math.pi


def obs_to_state(obs: Tensor) -> tuple[Tensor, Tensor]:
    """``[..., 3] (cos, sin, thdot) -> (th [...], thdot [...])``."""
    return torch.atan2(obs[..., 1], obs[..., 0]), obs[..., 2]


def state_to_obs(th: Tensor, thdot: Tensor) -> Tensor:
    """``(th [...], thdot [...]) -> [..., 3]``."""
    return torch.stack([torch.cos(th), torch.sin(th), thdot], dim=-1)


def step(th: Tensor, thdot: Tensor, u: Tensor, dyn: PendulumDynamics = PendulumDynamics()
         ) -> tuple[Tensor, Tensor, Tensor]:
    """One step for any batch shape: ``(th, thdot, u) -> (th', thdot', reward)``."""
    u = u.clamp(-dyn.max_torque, dyn.max_torque)
    reward = -(angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2)
    accel = 3 * dyn.g / (2 * dyn.length) * torch.sin(th) + 3.0 / (dyn.m * dyn.length**2) * u
    new_thdot = thdot + accel * dyn.dt
    if dyn.order == "v1":
        new_thdot = new_thdot.clamp(-dyn.max_speed, dyn.max_speed)
        new_th = th + new_thdot * dyn.dt
    else:
        new_th = th + new_thdot * dyn.dt
        new_thdot = new_thdot.clamp(-dyn.max_speed, dyn.max_speed)
    return new_th, new_thdot, reward


def rollout(obs: Tensor, actions: Tensor, dyn: PendulumDynamics = PendulumDynamics()
            ) -> tuple[Tensor, Tensor, Tensor]:
    """Apply ``actions: [..., B, H]`` from ``obs: [B, 3]`` (broadcast over leading dims).

    Returns ``(returns [..., B], th [..., B], thdot [..., B])``: the summed rewards
    of the H steps and the state after them."""
    th, thdot = obs_to_state(obs)
    th = th.expand(actions.shape[:-1])
    thdot = thdot.expand(actions.shape[:-1])
    total = torch.zeros_like(th)
    for k in range(actions.shape[-1]):
        th, thdot, r = step(th, thdot, actions[..., k], dyn)
        total = total + r
    return total, th, thdot


def make_critic(
    dyn: PendulumDynamics = PendulumDynamics(), terminal: Callable[[Tensor, Tensor], Tensor] | None = None
) -> Callable[[Tensor, Tensor], Tensor]:
    """CNT critic: the summed reward of each network's torque sequence from the
    input state: ``x: [B, 3]``, ``y: [N, B, H] -> [N, B]`` (paper Section 4.3).

    ``terminal(th [...], thdot [...]) -> [...]`` (beyond the paper) adds a value for
    the state the sequence ends in, so a short plan is scored for where it leaves
    the pendulum, not only for the H rewards on the way."""

    def pendulum_return(x: Tensor, y: Tensor) -> Tensor:
        total, th, thdot = rollout(x, y, dyn)
        return total if terminal is None else total + terminal(th, thdot).to(total.dtype)

    return pendulum_return


def sample_states(batch_size: int, generator: torch.Generator, max_angle: float = math.pi,
                  max_speed: float = 8.0) -> Tensor:
    """Observations ``[B, 3]`` with th ~ U(-max_angle, max_angle), thdot ~ U(-max_speed, max_speed)."""
    u = torch.rand(batch_size, 2, generator=generator, dtype=torch.float64) * 2 - 1
    return state_to_obs(u[:, 0] * max_angle, u[:, 1] * max_speed).float()


Planner = Callable[[np.ndarray, int], np.ndarray]
"""A test-time controller: (observations ``[E, 3]``, step t) -> planned torques ``[E, H]``, H >= apply."""


def run_episodes(planner: Planner, seeds: Sequence[int], apply: int = 5, steps: int = 200,
                 batch: int = 1000, record_theta: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Score a controller in gymnasium's real ``Pendulum-v1`` (paper Figure 6).

    Episode ``e`` starts from ``env.reset(seed=seeds[e])``; every ``apply`` steps the
    planner is asked for torques from the current observation and the first ``apply``
    are executed.  Up to ``batch`` environments run in lockstep so the planner is
    queried on a batch.  Returns ``(returns [E], theta [E, steps + 1] or None)``."""
    if apply < 1 or steps % apply:
        raise ValueError(f"apply={apply} must be >= 1 and divide steps={steps}")
    returns = np.zeros(len(seeds))
    thetas = np.zeros((len(seeds), steps + 1)) if record_theta else None
    for start in range(0, len(seeds), batch):
        chunk = list(seeds[start:start + batch])
        envs = [gym.make("Pendulum-v1") for _ in chunk]
        obs = np.stack([env.reset(seed=int(s))[0] for env, s in zip(envs, chunk, strict=True)])
        rows = slice(start, start + len(chunk))
        if thetas is not None:
            thetas[rows, 0] = np.arctan2(obs[:, 1], obs[:, 0])
        for t0 in range(0, steps, apply):
            plan = np.asarray(planner(obs.astype(np.float32), t0), dtype=np.float32)
            if plan.ndim != 2 or plan.shape[0] != len(chunk) or plan.shape[1] < apply:
                raise ValueError(f"planner returned shape {plan.shape}; expected [{len(chunk)}, >= {apply}]")
            for k in range(apply):
                for e, env in enumerate(envs):
                    obs[e], reward, *_ = env.step(plan[e, k:k + 1])
                    returns[start + e] += float(reward)
                if thetas is not None:
                    thetas[rows, t0 + k + 1] = np.arctan2(obs[:, 1], obs[:, 0])
        for env in envs:
            env.close()
    return returns, thetas


def network_planner(net: torch.nn.Module) -> Planner:
    """Wrap a torch policy ``[E, 3] -> [E, H]`` as a numpy ``Planner``."""

    @torch.no_grad()
    def plan(obs: np.ndarray, t: int) -> np.ndarray:
        out: np.ndarray = net(torch.as_tensor(obs)).numpy()
        return out

    return plan


def summarize(returns: np.ndarray, window: int = 100) -> dict[str, float]:
    """Mean, std, geometric mean (of -return, reported negative; returns are <= 0) and,
    when there are more than ``window`` episodes, the best mean over ``window``
    consecutive episodes (the paper's "best 100-episode" figure, Section 4.3)."""
    neg = np.maximum(-returns, 1e-12)
    out = {"mean": float(returns.mean()), "std": float(returns.std()),
           "geomean": float(-np.exp(np.log(neg).mean())), "episodes": int(len(returns))}
    if len(returns) > window:
        sums = np.convolve(returns, np.ones(window), mode="valid") / window
        out["best_window_mean"] = float(sums.max())
    return out


def make_policy(hidden: Sequence[int] = (30, 30, 30), horizon: int = 25, bounded: bool = True,
                dyn: PendulumDynamics = PendulumDynamics()) -> torch.nn.Module:
    """The paper's policy: state ``[B, 3]`` -> next ``horizon`` torques ``[B, horizon]``.

    Three hidden ReLU layers of 30 (paper Section 4.3).  ``bounded``: the output
    layer is ``max_torque * tanh(linear)``, so every torque lies in [-2, 2] and
    Eq. 1-3 act on the bounded torques the critic scores.  ``bounded=False`` (for
    the ablation): raw linear outputs; pair it with ``bound_torques`` in the critic
    and at test time, so Eq. 1-3 act on the raw outputs instead."""
    from ..nets import mlp

    net = mlp(3, list(hidden), horizon)
    return torch.nn.Sequential(*net, *bound_torques(dyn)) if bounded else net


def bound_torques(dyn: PendulumDynamics = PendulumDynamics()) -> torch.nn.Sequential:
    """``y -> max_torque * tanh(y)``, elementwise."""
    from ..nets import Affine

    return torch.nn.Sequential(torch.nn.Tanh(), Affine(dyn.max_torque))


def reset_states(batch_size: int, generator: torch.Generator) -> Tensor:
    """Initial observations ``[B, 3]`` as gymnasium's reset draws them: th ~ U(-pi, pi), thdot ~ U(-1, 1)."""
    return sample_states(batch_size, generator, max_speed=1.0)


@torch.no_grad()
def simulate_episodes(net: torch.nn.Module, obs: Tensor, apply: int = 5, steps: int = 200,
                      dyn: PendulumDynamics = PendulumDynamics()) -> Tensor:
    """Closed-loop episodes in the batched dynamics (the real env's twin, tested
    against it): from ``obs: [B, 3]`` query ``net`` every ``apply`` steps and apply
    the first ``apply`` torques; returns the episode returns ``[B]``."""
    return visited_states(net, obs, apply, steps, dyn)[0]


@torch.no_grad()
def visited_states(net: torch.nn.Module, obs: Tensor, apply: int = 5, steps: int = 200,
                   dyn: PendulumDynamics = PendulumDynamics()) -> tuple[Tensor, Tensor]:
    """The episodes of :func:`simulate_episodes`, also returning where ``net`` was
    queried: ``(returns [B], observations [B, steps // apply, 3])``."""
    th, thdot = obs_to_state(obs.double())
    total = torch.zeros_like(th)
    seen = []
    for _ in range(steps // apply):
        x = state_to_obs(th, thdot).float()
        seen.append(x)
        plan = net(x).double()
        for k in range(apply):
            th, thdot, r = step(th, thdot, plan[:, k], dyn)
            total = total + r
    return total, torch.stack(seen, dim=1)
