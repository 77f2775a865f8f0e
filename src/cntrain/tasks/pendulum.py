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

import numba
import numpy as np
import torch
from torch import Tensor

from ..core.trainer import lr_at
from .base import Task

__all__ = ["PendulumDynamics", "angle_normalize", "obs_to_state", "state_to_obs", "step", "rollout",
           "rollout_loop", "make_critic", "energy", "energy_deficit_value", "sample_states", "Planner",
           "run_episodes", "network_planner", "summarize", "make_policy", "bound_torques", "reset_states",
           "simulate_planner", "simulate_episodes", "episode_val_score", "chunked_cosine", "task",
           "PAPER_100", "PAPER_10K"]

# Paper Table 4 (best 100-episode window) and Table 5 (10,000 episodes), Pendulum-v0.
PAPER_100: dict[str, dict[str, float]] = {
    "ddpg": {"mean": -134.48, "std": 9.07},
    "theta1": {"mean": -136.41, "std": 93.25, "geomean": -72.051},
    "theta2": {"mean": -127.84, "std": 81.79, "geomean": -73.66},
    "theta3": {"mean": -128.32, "std": 88.72, "geomean": -53.35},
}
PAPER_10K: dict[str, dict[str, float]] = {
    "ddpg": {"mean": -157.48, "std": 19.07},
    "theta1": {"mean": -143.22, "std": 97.41},
    "theta2": {"mean": -145.94, "std": 86.98},
    "theta3": {"mean": -141.23, "std": 101.11},
}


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
    of the H steps and the state after them.  CPU float32/float64 tensors that need
    no gradient (the CNT critic, the CEM planner) run the compiled kernel
    :func:`_rollout_kernel`; anything else (the gradient oracle's backward, other
    devices) runs :func:`rollout_loop`, the torch reference it is tested against."""
    if (obs.device.type == "cpu" and actions.device.type == "cpu" and obs.dtype == actions.dtype
            and actions.dtype in (torch.float32, torch.float64) and actions.dim() >= 2
            and not (torch.is_grad_enabled() and (obs.requires_grad or actions.requires_grad))):
        th, thdot = obs_to_state(obs.detach())
        return _rollout_compiled(th, thdot, actions, dyn)
    return rollout_loop(obs, actions, dyn)


def _rollout_compiled(th: Tensor, thdot: Tensor, actions: Tensor, dyn: PendulumDynamics
                      ) -> tuple[Tensor, Tensor, Tensor]:
    """The kernel on states ``th, thdot`` (broadcast to ``actions.shape[:-1]``), ``actions: [..., H]``."""
    lead = actions.shape[:-1]
    th = th.expand(lead).contiguous().reshape(-1)
    thdot = thdot.expand(lead).contiguous().reshape(-1)
    u = actions.detach().contiguous().reshape(-1, actions.shape[-1])
    total, th_end, thdot_end = (torch.empty_like(th) for _ in range(3))
    f = np.float32 if actions.dtype == torch.float32 else np.float64
    _rollout_kernel(th.numpy(), thdot.numpy(), u.numpy(), f(3 * dyn.g / (2 * dyn.length)),
                    f(3.0 / (dyn.m * dyn.length**2)), f(dyn.dt), f(dyn.max_speed), f(dyn.max_torque),
                    dyn.order == "v0", f(math.pi), f(0.1), f(0.001), total.numpy(), th_end.numpy(),
                    thdot_end.numpy())
    return total.view(lead), th_end.view(lead), thdot_end.view(lead)


@numba.njit(cache=True, nogil=True)
def _rollout_kernel(th0: np.ndarray, thdot0: np.ndarray, u: np.ndarray, g_coef: np.floating,
                    u_coef: np.floating, dt: np.floating, max_speed: np.floating, max_torque: np.floating,
                    v0: bool, pi: np.floating, c_speed: np.floating, c_torque: np.floating,
                    total: np.ndarray, th_end: np.ndarray, thdot_end: np.ndarray) -> None:
    """:func:`step` H times for each of M rows, in the inputs' precision:
    ``th0, thdot0: [M]``, ``u: [M, H]`` -> writes ``total, th_end, thdot_end: [M]``.
    The constants come in as scalars of that precision, so float32 stays float32."""
    m, h = u.shape
    two_pi = pi + pi
    for i in range(m):
        th, w = th0[i], thdot0[i]
        acc = w - w  # zero of the row's type
        for k in range(h):
            a = min(max(u[i, k], -max_torque), max_torque)
            shifted = th + pi
            wrapped = shifted - two_pi * np.floor(shifted / two_pi) - pi  # angle_normalize
            acc = acc - (wrapped * wrapped + c_speed * (w * w) + c_torque * (a * a))
            w = w + (g_coef * np.sin(th) + u_coef * a) * dt
            if v0:
                th = th + w * dt
                w = min(max(w, -max_speed), max_speed)
            else:
                w = min(max(w, -max_speed), max_speed)
                th = th + w * dt
        total[i], th_end[i], thdot_end[i] = acc, th, w


def rollout_loop(obs: Tensor, actions: Tensor, dyn: PendulumDynamics = PendulumDynamics()
                 ) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`rollout` as a loop of batched torch steps (any device and dtype,
    differentiable): the reference the compiled kernel is tested against."""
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


def energy(th: Tensor, thdot: Tensor, dyn: PendulumDynamics = PendulumDynamics()) -> Tensor:
    """The unforced pendulum's conserved energy per unit inertia, ``[...] -> [...]``:
    ``E = thdot^2 / 2 + 3 g / (2 l) (cos th - 1)`` (the dynamics' ``thdot' = 3 g / (2 l) sin th``
    conserves it), 0 upright at rest, ``-3 g / l`` (-30) hanging at rest."""
    return 0.5 * thdot.square() + 1.5 * dyn.g / dyn.length * (torch.cos(th) - 1.0)


def energy_deficit_value(dyn: PendulumDynamics = PendulumDynamics(), target: float = 0.0
                         ) -> Callable[[Tensor, Tensor], Tensor]:
    """A hand-made terminal value for :func:`make_critic` (beyond the paper):
    ``-max(0, target - E)`` of the state a plan ends in (:func:`energy`), so a plan that leaves the
    pendulum short of the energy to reach the top (``target`` 0: upright at rest; a little above 0
    asks for a margin) is charged for the deficit, and one with enough energy is not:
    ``(th [...], thdot [...]) -> [...]``.  Unlike a value grid or a rollout, it is smooth in the
    torques (it needs no base controller), and it rewards the pumping that a 25-step return alone
    barely sees near the bottom (docs/pendulum.md)."""
    if not math.isfinite(target):
        raise ValueError(f"energy_deficit_value: target must be a finite energy (0: upright at rest), "
                         f"got {target}")

    def value(th: Tensor, thdot: Tensor) -> Tensor:
        return -(target - energy(th, thdot, dyn)).clamp(min=0.0)

    return value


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
    import gymnasium as gym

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


def make_policy(hidden: Sequence[int] = (30, 30, 30), horizon: int = 25,
                dyn: PendulumDynamics = PendulumDynamics()) -> torch.nn.Module:
    """The paper's policy: state ``[B, 3]`` -> next ``horizon`` torques ``[B, horizon]``.

    Three hidden ReLU layers of 30 (paper Section 4.3); the output layer is
    ``max_torque * tanh(linear)``, so every torque lies in [-2, 2] and Eq. 1-3 act on
    the bounded torques the critic scores."""
    from ..nets import mlp

    net = mlp(3, list(hidden), horizon)
    return torch.nn.Sequential(*net, *bound_torques(dyn))


def bound_torques(dyn: PendulumDynamics = PendulumDynamics()) -> torch.nn.Sequential:
    """``y -> max_torque * tanh(y)``, elementwise."""
    from ..nets import Affine

    return torch.nn.Sequential(torch.nn.Tanh(), Affine(dyn.max_torque))


def reset_states(batch_size: int, generator: torch.Generator) -> Tensor:
    """Initial observations ``[B, 3]`` as gymnasium's reset draws them: th ~ U(-pi, pi), thdot ~ U(-1, 1)."""
    return sample_states(batch_size, generator, max_speed=1.0)


def simulate_planner(planner: Planner, obs: Tensor, apply: int = 5, steps: int = 200,
                     dyn: PendulumDynamics = PendulumDynamics()) -> Tensor:
    """Closed-loop episodes of a test-time controller (a ``Planner``, as :func:`run_episodes` flies
    it in gymnasium) in the batched dynamics instead: from ``obs: [B, 3]`` the planner is asked every
    ``apply`` steps (float32 observations, step index t) and its first ``apply`` torques are applied;
    returns the episode returns ``[B]`` (float64)."""
    if apply < 1 or steps % apply:
        raise ValueError(f"apply={apply} must be >= 1 and divide steps={steps}")
    th, thdot = obs_to_state(obs.double())
    total = torch.zeros_like(th)
    for t0 in range(0, steps, apply):
        plan = torch.as_tensor(planner(state_to_obs(th, thdot).float().numpy(), t0), dtype=torch.float64)
        for k in range(apply):
            th, thdot, r = step(th, thdot, plan[:, k], dyn)
            total = total + r
    return total


@torch.no_grad()
def simulate_episodes(net: torch.nn.Module, obs: Tensor, apply: int = 5, steps: int = 200,
                      dyn: PendulumDynamics = PendulumDynamics()) -> Tensor:
    """Closed-loop episodes in the batched dynamics (the real env's twin, tested
    against it): from ``obs: [B, 3]`` query ``net`` every ``apply`` steps and apply
    the first ``apply`` torques; returns the episode returns ``[B]`` (float64)."""
    th, thdot = obs_to_state(obs.double())
    total = torch.zeros_like(th)
    for _ in range(steps // apply):
        plan = net(state_to_obs(th, thdot).float()).double()
        for k in range(apply):
            th, thdot, r = step(th, thdot, plan[:, k], dyn)
            total = total + r
    return total


def episode_val_score(x0: Tensor, apply: int = 5) -> Callable[[list[torch.nn.Module]], list[float]]:
    """The trainer's ``val_score`` for the pendulum: each network's mean return over closed-loop
    episodes from the validation starts ``x0: [E, 3]`` (:func:`simulate_episodes`, re-planning
    every ``apply`` steps), so every network is kept where it flies best, not where its 25-step
    critic is best (which keeps networks that fail closed loop)."""

    def score(networks: list[torch.nn.Module]) -> list[float]:
        return [float(simulate_episodes(net, x0, apply).mean()) for net in networks]

    return score


def chunked_cosine(lr: float, lr_final: float, every: int, max_steps: int) -> Callable[[int], float]:
    """The pendulum's learning rate as a trainer ``lr_schedule``: a cosine from ``lr`` down to
    ``lr_final`` over steps ``0..c`` where ``c`` is the end of the current ``every``-step chunk
    (the next evaluation, at most ``max_steps``), so the rate sweeps down to ``lr_final`` before
    every evaluation, from peaks that shrink as training goes on.  ``step`` is 0-based."""
    if every < 1 or max_steps < 1:
        raise ValueError(f"chunked_cosine: every={every} and max_steps={max_steps} must be >= 1")

    def at(step: int) -> float:
        end = min(max_steps, -(-(step + 1) // every) * every)
        return lr_at(step, end, lr, "cosine", lr_final, 0)

    return at


def task(hidden: Sequence[int] = (30, 30, 30), horizon: int = 25, apply: int = 5,
         terminal_weight: float = 0.0, episodes: int = 100, eval_seed: int = 10_000) -> Task:
    """The pendulum as a :class:`~cntrain.tasks.base.Task` (paper Section 4.3).

    ``sample``: states th ~ U(-pi, pi), thdot ~ U(-8, 8) (every state the controller can meet);
    ``critic``: the ``horizon``-step return of each plan (:func:`make_critic`), plus
    ``terminal_weight`` x the energy-deficit value of its end state when ``terminal_weight > 0``
    (beyond the paper, :func:`energy_deficit_value`); ``make_network``: the ``2 tanh``-bounded
    policy (:func:`make_policy`); ``evaluate``: :func:`summarize` (mean, std, geomean) of the returns
    of ``episodes`` gymnasium episodes from ``reset(seed=eval_seed + e)``, ``horizon`` planned /
    ``apply`` applied; ``paper``: Table 4 (best 100-episode window)."""
    if terminal_weight < 0 or not math.isfinite(terminal_weight):
        raise ValueError(f"task: terminal_weight must be finite and >= 0 (0: none), got {terminal_weight}")
    terminal: Callable[[Tensor, Tensor], Tensor] | None = None
    if terminal_weight > 0:
        value = energy_deficit_value()
        terminal = value
        if terminal_weight != 1.0:
            def terminal(th: Tensor, thdot: Tensor) -> Tensor:
                return terminal_weight * value(th, thdot)

    def evaluate(net: torch.nn.Module) -> dict[str, float]:
        returns = run_episodes(network_planner(net), range(eval_seed, eval_seed + episodes), apply=apply)[0]
        return summarize(returns)

    return Task("pendulum", sample=sample_states, critic=make_critic(terminal=terminal),
                make_network=lambda: make_policy(hidden, horizon), evaluate=evaluate, paper=PAPER_100)
