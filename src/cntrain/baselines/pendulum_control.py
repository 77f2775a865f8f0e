"""Model-based pendulum controllers that bound what a policy can reach (issue 4).

- ``CEMPlanner``: the paper's own protocol (plan H torques, apply the first few,
  re-plan; Section 4.3, Figure 6) driven by the cross-entropy method on the *true*
  batched dynamics instead of a network.  Row ``planner25`` of the results: the
  ceiling of the 25-action design.
- ``DPController``: finite-horizon dynamic programming on a (th, thdot) grid with
  bilinear interpolation and discretised torques over the whole 200-step episode;
  its greedy policy (re-planned every step) is the row ``dp``, the optimum any
  controller can approach.
- ``RolloutPlanner`` (beyond the paper): one step of policy improvement on a trained
  controller at test time (the rollout algorithm): perturbed copies of the controller's
  next torques are each scored by their true return to the episode's end with the
  controller flying the rest, and the best is applied.  Rows ``thetaK_rollout``.

All take observations ``[E, 3]`` and the step index ``t`` within the episode and
return torques ``[E, H]`` (a ``pendulum.Planner``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..tasks import pendulum

__all__ = ["CEMPlanner", "DPController", "RolloutPlanner"]

_DYN = pendulum.PendulumDynamics()


@dataclass
class CEMPlanner:
    """Cross-entropy planning of ``horizon`` torques on the true batched model."""

    horizon: int = 25
    """Planned torques per query (paper: 25)."""
    population: int = 400
    """Sampled torque sequences per state and iteration."""
    elites: int = 40
    """Best sequences refitted each iteration."""
    iterations: int = 10
    """CEM iterations per query."""
    seed: int = 0
    """Seed of the sampling generator."""
    dyn: pendulum.PendulumDynamics = _DYN
    """The model planned on (the true one)."""

    def __call__(self, obs: np.ndarray, t: int = 0) -> np.ndarray:
        """``obs: [E, 3] -> [E, horizon]``: the best sequence found (not the mean)."""
        gen = torch.Generator().manual_seed(self.seed)
        x = torch.as_tensor(obs, dtype=torch.float64)
        e, lim = x.shape[0], self.dyn.max_torque
        mu = torch.zeros(e, self.horizon, dtype=torch.float64)
        best = torch.zeros_like(mu)
        best_ret = torch.full((e,), -math.inf, dtype=torch.float64)
        sigma = torch.full_like(mu, lim)
        rows = torch.arange(e)
        for _ in range(self.iterations):
            noise = torch.randn(self.population, e, self.horizon, generator=gen, dtype=torch.float64)
            seqs = (mu + sigma * noise).clamp(-lim, lim)  # [P, E, H]
            ret = pendulum.rollout(x, seqs, self.dyn)[0]  # [P, E]
            top = ret.topk(self.elites, dim=0)
            elite = seqs[top.indices, rows]  # [K, E, H]
            mu, sigma = elite.mean(0), elite.std(0) + 1e-3
            better = top.values[0] > best_ret
            best[better] = elite[0][better]
            best_ret = torch.where(better, top.values[0], best_ret)
        out: np.ndarray = best.float().numpy()
        return out


class DPController:
    """Finite-horizon DP over ``steps`` steps on an ``n_theta x n_speed`` grid.

    ``V_T = 0``; ``V_t(s) = max_u r(s, u) + V_{t+1}(f(s, u))`` with ``u`` on
    ``n_torques`` evenly spaced values in [-2, 2] and ``V_{t+1}`` bilinearly
    interpolated (periodic in th, clamped in thdot).  At run time the greedy
    torque of the same Bellman backup is taken from the true state."""

    def __init__(
        self,
        n_theta: int = 300,
        n_speed: int = 301,
        n_torques: int = 41,
        steps: int = 200,
        dyn: pendulum.PendulumDynamics = _DYN,
    ) -> None:
        if min(n_theta, n_speed, n_torques) < 3 or steps < 1:
            raise ValueError("DPController needs >= 3 grid points per axis and torque levels, and steps >= 1")
        self.dyn, self.steps = dyn, steps
        self.n_theta, self.n_speed = n_theta, n_speed
        self.torques = torch.linspace(-dyn.max_torque, dyn.max_torque, n_torques, dtype=torch.float64)
        th = torch.arange(n_theta, dtype=torch.float64) * (2 * math.pi / n_theta) - math.pi
        w = torch.linspace(-dyn.max_speed, dyn.max_speed, n_speed, dtype=torch.float64)
        self._th, self._w = torch.meshgrid(th, w, indexing="ij")  # [n_theta, n_speed]
        self.values = torch.zeros(steps + 1, n_theta, n_speed, dtype=torch.float64)  # V_t, V_steps = 0
        for t in range(steps - 1, -1, -1):
            self.values[t] = self._q(self._th, self._w, self.values[t + 1]).amax(-1)

    def _interp(self, v: Tensor, th: Tensor, w: Tensor) -> Tensor:
        """Bilinear interpolation of grid values ``v`` at states of any shape."""
        fi = (pendulum.angle_normalize(th) + math.pi) * (self.n_theta / (2 * math.pi))
        fj = (w.clamp(-self.dyn.max_speed, self.dyn.max_speed) + self.dyn.max_speed) * (
            (self.n_speed - 1) / (2 * self.dyn.max_speed)
        )
        i0, j0 = fi.floor(), fj.floor().clamp(max=self.n_speed - 2)
        a, b = fi - i0, fj - j0
        i0l, j0l = i0.long() % self.n_theta, j0.long()
        i1l = (i0l + 1) % self.n_theta
        return (
            (1 - a) * (1 - b) * v[i0l, j0l]
            + a * (1 - b) * v[i1l, j0l]
            + (1 - a) * b * v[i0l, j0l + 1]
            + a * b * v[i1l, j0l + 1]
        )

    def _q(self, th: Tensor, w: Tensor, v_next: Tensor) -> Tensor:
        """``Q(s, u)`` for states ``[...]`` and every torque: ``[..., n_torques]``."""
        th2, w2, r = pendulum.step(th[..., None], w[..., None], self.torques, self.dyn)
        return r + self._interp(v_next, th2, w2)

    def value(self, obs: np.ndarray, t: int = 0) -> np.ndarray:
        """Interpolated optimal value-to-go ``V_t`` at observations ``[E, 3]``."""
        th, w = pendulum.obs_to_state(torch.as_tensor(obs, dtype=torch.float64))
        out: np.ndarray = self._interp(self.values[t], th, w).numpy()
        return out

    def greedy_plan(self, th: Tensor, w: Tensor, horizon: int, t: int = 0) -> Tensor:
        """The greedy torques of ``horizon`` steps from step ``t``, each taken from the state the
        previous ones lead to on the batched model: ``th, w [E] (float64) -> [E, horizon]``
        (an open-loop plan of the DP policy, e.g. to score it with a CNT critic)."""
        torques = []
        for k in range(t, t + horizon):
            u = self.torques[self._q(th, w, self.values[min(k + 1, self.steps)]).argmax(-1)]
            torques.append(u)
            th, w, _ = pendulum.step(th, w, u, self.dyn)
        return torch.stack(torques, -1)

    def __call__(self, obs: np.ndarray, t: int = 0) -> np.ndarray:
        """Greedy torque ``[E, 1]`` at step ``t`` of the episode."""
        th, w = pendulum.obs_to_state(torch.as_tensor(obs, dtype=torch.float64))
        out: np.ndarray = self.greedy_plan(th, w, 1, t).float().numpy()
        return out


@dataclass
class RolloutPlanner:
    """Beyond the paper: the rollout algorithm (one step of policy improvement, Bertsekas) around a
    trained controller, using the true batched model at test time.

    At step ``t`` of an episode the base controller's own next ``apply`` torques (flown closed loop
    on the model, re-planning every ``base_apply``) are candidate 0; ``candidates - 1`` more add
    seeded Gaussian noise of std ``sigma`` (clipped to the torque limit).  Each candidate is scored
    by its true return to the end of the ``steps``-step episode: its torques, then the base
    controller flying the rest.  The best is returned.  On the model, an episode flown this way never
    returns less than the base controller's from the same start (candidate 0 is always there, and
    where it leads the base controller's continuation is again a candidate); in gymnasium the
    float32 steps make that hold up to rounding.  ``candidates = 1`` returns the base's torques."""

    base: pendulum.Planner
    """The controller improved: observations ``[E, 3]`` and step ``t`` -> torques ``[E, >= base_apply]``
    (e.g. ``pendulum.network_planner(net)`` of a CNT network)."""
    base_apply: int = 5
    """Torques the base controller applies per query (CNT: 5, the paper's protocol; SB3: 1)."""
    candidates: int = 256
    """Torque sequences scored per query, the base's own included (default picked by simulated
    validation episodes)."""
    sigma: float = 1.5
    """Std (N m) of the noise added to the base's torques for candidates 1, 2, ... (picked likewise)."""
    apply: int = 5
    """Torques per query (returned and applied); the episode's run must use the same."""
    steps: int = 200
    """Episode length: each candidate is scored to its end."""
    seed: int = 0
    """Seed of the noise; query ``t`` draws from seed + t, so a run repeats exactly."""
    dyn: pendulum.PendulumDynamics = _DYN
    """The model flown (the true one)."""

    def __post_init__(self) -> None:
        if self.candidates < 1:
            raise ValueError(f"RolloutPlanner: candidates must be >= 1, got {self.candidates}")
        if not (math.isfinite(self.sigma) and self.sigma >= 0):
            raise ValueError(f"RolloutPlanner: sigma must be a finite std >= 0 (N m), got {self.sigma}")
        for name, a in (("apply", self.apply), ("base_apply", self.base_apply)):
            if a < 1 or self.steps % a:
                raise ValueError(f"RolloutPlanner: {name}={a} must be >= 1 and divide steps={self.steps}")

    def _fly(self, th: Tensor, w: Tensor, first: Tensor | None, t: int, n: int) -> tuple[Tensor, Tensor]:
        """Fly ``n`` steps from step ``t`` on the model: the torques ``first [B, k]`` (if any), then the
        base controller, re-queried every ``base_apply`` steps from the end of ``first``.  Returns the
        return ``[B]`` and the torques applied ``[B, n]``."""
        total, applied, plan, k0 = torch.zeros_like(th), [], None, 0
        for k in range(n):
            if first is not None and k < first.shape[1]:
                u = first[:, k]
            else:
                if plan is None or (k - k0) % self.base_apply == 0:
                    obs = pendulum.state_to_obs(th, w).float().numpy()
                    plan, k0 = torch.as_tensor(self.base(obs, t + k), dtype=torch.float64), k
                u = plan[:, (k - k0) % self.base_apply]
            applied.append(u)
            th, w, r = pendulum.step(th, w, u, self.dyn)
            total = total + r
        return total, torch.stack(applied, -1)

    def __call__(self, obs: np.ndarray, t: int = 0) -> np.ndarray:
        """``obs: [E, 3] -> [E, apply]``: the best-scoring candidate's torques."""
        th, w = pendulum.obs_to_state(torch.as_tensor(obs, dtype=torch.float64))
        n = min(self.apply, self.steps - t)
        own = self._fly(th, w, None, t, n)[1]  # [E, n]: candidate 0
        if self.candidates == 1:
            return own.float().numpy()
        gen = torch.Generator().manual_seed(self.seed + t)
        noise = self.sigma * torch.randn(self.candidates - 1, *own.shape, generator=gen, dtype=torch.float64)
        lim = self.dyn.max_torque
        cand = torch.cat([own[None], (own[None] + noise).clamp(-lim, lim)])  # [C, E, n]
        c, e = cand.shape[:2]
        score = self._fly(th.repeat(c), w.repeat(c), cand.reshape(c * e, n), t, self.steps - t)[0]
        best = score.view(c, e).argmax(0)  # [E]
        out: np.ndarray = cand[best, torch.arange(e)].float().numpy()
        return out
