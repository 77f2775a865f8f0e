"""MuJoCo rollouts as the CNT critic, for any MJCF model (beyond the paper; extra ``mujoco``).

A network maps an input (an observation, or the full physics state) to ``K`` planned controls
``[B, K * nu]``, bounded to the actuators' ``ctrlrange`` inside the network
(:func:`bound_controls`: ``mid + half * tanh``, like the pendulum's ``2 tanh``).  The critic
(:class:`MujocoCritic`) turns each input into a full physics state (``mj_getState`` layout,
``mjSTATE_FULLPHYSICS``), plays every plan open loop through MuJoCo's own batched
``mujoco.rollout`` (C, multi-threaded, the GIL released), each control held for ``frame_skip``
physics steps as gymnasium's ``MujocoEnv.do_simulation`` does, and scores it by
``reward(states, controls)`` summed over the ``K`` steps, so ``critic(x: [B, in], y: [N, B, K *
nu]) -> [N, B]``.  :class:`CEMPlanner` is the true-model planner over the same critic, and
:func:`bench_physics` measures the critic's physics steps/s against gymnasium's stepping.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from .._extras import require_extra

__all__ = ["Reward", "Terminal", "StateOf", "MujocoCritic", "ctrl_bounds", "bound_controls", "make_policy",
           "state_size", "get_state", "CEMPlanner", "bench_physics"]

Reward = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``reward(states [M, K, nstate], controls [M, K, nu]) -> [M, K]``: the reward of each step from the
full physics state after it (``mjSTATE_FULLPHYSICS`` layout) and the control applied in it."""
Terminal = Callable[[np.ndarray], np.ndarray]
"""``terminal(states [M, nstate]) -> [M]``: a value of the state a plan ends in, added to its return."""
StateOf = Callable[[np.ndarray], np.ndarray]
"""``state_of(x [B, in]) -> states [B, nstate]`` (float64): the full physics state an input stands for."""


def _mujoco() -> Any:
    return require_extra("mujoco", "mujoco", "the MuJoCo critic (cntrain.tasks.mujoco)")


def state_size(model: Any) -> int:
    """Length of a full physics state (``mjSTATE_FULLPHYSICS``) of ``model``."""
    mj = _mujoco()
    return int(mj.mj_stateSize(model, mj.mjtState.mjSTATE_FULLPHYSICS))


def get_state(model: Any, data: Any) -> np.ndarray:
    """The full physics state ``[nstate]`` of ``data`` (``mj_getState``, ``mjSTATE_FULLPHYSICS``)."""
    mj = _mujoco()
    out = np.empty(state_size(model))
    mj.mj_getState(model, data, out, mj.mjtState.mjSTATE_FULLPHYSICS)
    return out


def ctrl_bounds(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(low [nu], high [nu])``: the actuators' ``ctrlrange``; every actuator must be ctrl-limited."""
    if model.nu < 1:
        raise ValueError("the MuJoCo model has no actuators: there are no controls to plan")
    limited = np.asarray(model.actuator_ctrllimited, dtype=bool)
    rng = np.asarray(model.actuator_ctrlrange, dtype=np.float64).reshape(model.nu, 2)
    if not limited.all() or not (rng[:, 1] > rng[:, 0]).all():
        bad = [i for i in range(model.nu) if not limited[i] or rng[i, 1] <= rng[i, 0]]
        raise ValueError(f"actuators {bad} have no ctrlrange (ctrllimited='true' ctrlrange='lo hi' in the "
                         "MJCF): the network's controls must be bounded")
    return rng[:, 0].copy(), rng[:, 1].copy()


def bound_controls(low: Sequence[float] | np.ndarray, high: Sequence[float] | np.ndarray, horizon: int
                   ) -> nn.Sequential:
    """``y: [B, K * nu] -> mid + half * tanh(y)``, the K controls laid out step by step (``[K, nu]``
    row-major), so every control lies inside ``[low, high]`` (the pendulum's ``2 tanh``, per actuator)."""
    from ..nets import Affine

    lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    mid, half = np.tile((hi + lo) / 2, horizon), np.tile((hi - lo) / 2, horizon)
    return nn.Sequential(nn.Tanh(), Affine(half.tolist(), mid.tolist()))


def make_policy(in_features: int, hidden: Sequence[int], horizon: int, low: Sequence[float] | np.ndarray,
                high: Sequence[float] | np.ndarray) -> nn.Sequential:
    """ReLU MLP ``[B, in] -> [B, horizon * nu]`` whose outputs are bounded by :func:`bound_controls`
    (a plain Sequential of Linear / ReLU / Tanh / Affine, so the stacked ensemble runs fused)."""
    from ..nets import mlp

    if horizon < 1:
        raise ValueError(f"make_policy: horizon must be >= 1, got {horizon}")
    net = mlp(in_features, list(hidden), horizon * len(low))
    return nn.Sequential(*net, *bound_controls(low, high, horizon))


class MujocoCritic:
    """``critic(x: [B, in], y: [N, B, K * nu]) -> [N, B]``: the summed reward of each plan rolled out
    by ``mujoco.rollout`` from the state each input stands for (``state_of``; default: ``x`` is the
    full physics state).  Plans are scored as given (MuJoCo clamps controls to ``ctrlrange`` in the
    dynamics; the reward sees the unclamped control, as gymnasium's does).  Rollouts start with a
    zero solver warm start, so a score depends on its inputs only (not on the thread or the batch).

    Args:
        model: a ``mujoco.MjModel`` (all actuators ctrl-limited).
        reward: :data:`Reward` of the steps' states and controls.
        horizon: K, the planned controls per input.
        frame_skip: physics steps per control (gymnasium's ``frame_skip``).
        nthread: threads of the rollout pool (1: the calling thread, no pool).
        state_of: :data:`StateOf`, input -> full physics state (None: identity).
        terminal: :data:`Terminal` added to each plan's return (None: the plain K-step return).
    """

    def __init__(self, model: Any, reward: Reward, horizon: int, frame_skip: int = 1, nthread: int = 1,
                 state_of: StateOf | None = None, terminal: Terminal | None = None) -> None:
        if horizon < 1 or frame_skip < 1 or nthread < 1:
            raise ValueError(f"MujocoCritic: horizon ({horizon}), frame_skip ({frame_skip}) and nthread "
                             f"({nthread}) must be >= 1")
        self.low, self.high = ctrl_bounds(model)
        self.model, self.reward, self.horizon, self.frame_skip = model, reward, horizon, frame_skip
        self.nthread, self.state_of, self.terminal = nthread, state_of, terminal
        self.nu, self.nstate = int(model.nu), state_size(model)
        self._pool: Any = None
        self._data: list[Any] = []

    def __getstate__(self) -> dict[str, Any]:
        """Pickles without the thread pool and its ``MjData`` (rebuilt on first use)."""
        return {**self.__dict__, "_pool": None, "_data": []}

    def _ensure_pool(self) -> None:
        if self._pool is None:
            mj, rollout = _mujoco(), require_extra("mujoco.rollout", "mujoco", "the MuJoCo critic")
            self._data = [mj.MjData(self.model) for _ in range(self.nthread)]
            self._pool = rollout.Rollout(nthread=0 if self.nthread == 1 else self.nthread)

    def rollout(self, states0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """``states0: [M, nstate]``, ``controls: [M, K', nu]`` -> the state after each of the K'
        controls ``[M, K', nstate]`` (each held ``frame_skip`` physics steps), float64."""
        s0 = np.ascontiguousarray(states0, dtype=np.float64)
        u = np.asarray(controls, dtype=np.float64)
        if s0.ndim != 2 or s0.shape[1] != self.nstate or u.ndim != 3 or u.shape[0] != len(s0) \
                or u.shape[2] != self.nu:
            raise ValueError(f"rollout: states0 {s0.shape} must be [M, {self.nstate}] and controls {u.shape} "
                             f"[M, K, {self.nu}]")
        self._ensure_pool()
        m, k = u.shape[:2]
        held = np.ascontiguousarray(np.repeat(u, self.frame_skip, axis=1))  # [M, K * fs, nu]
        out = np.empty((m, k * self.frame_skip, self.nstate))
        data = self._data if self.nthread > 1 else self._data[0]
        self._pool.rollout([self.model] * m, data, s0, held, initial_warmstart=np.zeros((m, self.model.nv)),
                           state=out)
        return out[:, self.frame_skip - 1::self.frame_skip]

    def scores(self, states0: np.ndarray, plans: np.ndarray) -> np.ndarray:
        """``states0: [M, nstate]``, ``plans: [M, K * nu]`` -> the plans' summed rewards (plus the
        terminal value of their last state) ``[M]``."""
        controls = np.asarray(plans, dtype=np.float64).reshape(len(plans), self.horizon, self.nu)
        states = self.rollout(states0, controls)
        total: np.ndarray = np.asarray(self.reward(states, controls)).sum(axis=1)
        if self.terminal is not None:
            total = total + np.asarray(self.terminal(states[:, -1]))
        return total

    def states(self, x: Tensor | np.ndarray) -> np.ndarray:
        """Full physics states ``[B, nstate]`` (float64) of the inputs ``x: [B, in]``."""
        xs = x.detach().cpu().double().numpy() if isinstance(x, Tensor) else np.asarray(x, np.float64)
        s = xs if self.state_of is None else np.asarray(self.state_of(xs), dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != self.nstate:
            raise ValueError(f"MujocoCritic: inputs give states of shape {s.shape}, "
                             f"expected [B, {self.nstate}]")
        return s

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        """``x: [B, in]``, ``y: [N, B, K * nu]`` -> summed rewards ``[N, B]`` in ``y``'s dtype."""
        if y.dim() != 3 or y.shape[2] != self.horizon * self.nu or y.shape[1] != x.shape[0]:
            raise ValueError(f"MujocoCritic: y {tuple(y.shape)} must be [N, {x.shape[0]}, "
                             f"{self.horizon * self.nu}] (horizon {self.horizon} x {self.nu} controls)")
        n, b = y.shape[:2]
        s0 = np.tile(self.states(x), (n, 1))  # [N * B, nstate], network-major like y.flatten(0, 1)
        plans = y.detach().cpu().double().reshape(n * b, -1).numpy()
        return torch.as_tensor(self.scores(s0, plans).reshape(n, b), dtype=y.dtype, device=y.device)


class CEMPlanner:
    """Cross-entropy planning over a :class:`MujocoCritic` (the true model): per input, ``population``
    plans (the mean among them) from a Gaussian clipped to ``ctrlrange``, refitted to the ``elites``
    best for ``iterations`` rounds; returns the best plan found.  Used as a test-time planner
    (``plan(x [E, in], t) -> [E, K * nu]``) it is the ceiling of a K-planned design.  With
    ``warm_start`` a call at step ``t > 0`` on as many inputs as the last call starts its mean from the
    last call's best plans shifted by the steps in between (receding-horizon MPC); ``t = 0`` starts cold."""

    def __init__(self, critic: MujocoCritic, population: int = 200, elites: int = 20, iterations: int = 5,
                 seed: int = 0, init_std: float = 0.5, warm_start: bool = True) -> None:
        if population < 2 or not 1 <= elites < population or iterations < 1 or not init_std > 0:
            raise ValueError(f"CEMPlanner: need population >= 2 ({population}), 1 <= elites < population "
                             f"({elites}), iterations >= 1 ({iterations}), init_std > 0 ({init_std})")
        self.critic, self.population, self.elites, self.iterations = critic, population, elites, iterations
        self.seed, self.init_std, self.warm_start = seed, init_std, warm_start
        self._last: tuple[int, np.ndarray] | None = None  # (t, best plans [E, K * nu]) of the last call

    def __call__(self, x: np.ndarray, t: int = 0) -> np.ndarray:
        """``x: [E, in]`` -> the best plans ``[E, K * nu]`` (float64); seeded by ``seed`` and ``t``."""
        c = self.critic
        rng = np.random.default_rng([self.seed, t])
        s0 = np.repeat(c.states(x), self.population, axis=0)  # [E * P, nstate], input-major
        e, d = len(x), c.horizon * c.nu
        lo, hi = np.tile(c.low, c.horizon), np.tile(c.high, c.horizon)
        mu = np.tile((lo + hi) / 2, (e, 1))
        if self.warm_start and self._last is not None and t > self._last[0] and len(self._last[1]) == e:
            shift = min(t - self._last[0], c.horizon) * c.nu  # the steps executed since the last plan
            mu = np.concatenate([self._last[1][:, shift:], mu[:, :shift]], axis=1)
        sigma = np.tile(self.init_std * (hi - lo) / 2, (e, 1))
        best, best_ret = mu.copy(), np.full(e, -math.inf)
        for _ in range(self.iterations):
            noise = rng.standard_normal((e, self.population, d))
            noise[:, 0] = 0.0  # the mean itself is a candidate
            plans = np.clip(mu[:, None] + sigma[:, None] * noise, lo, hi)
            ret = c.scores(s0, plans.reshape(-1, d)).reshape(e, self.population)
            order = np.argsort(-ret, axis=1)[:, :self.elites]
            elite = np.take_along_axis(plans, order[..., None], axis=1)  # [E, elites, d]
            mu, sigma = elite.mean(1), elite.std(1) + 1e-3
            top = np.take_along_axis(ret, order[:, :1], axis=1)[:, 0]
            better = top > best_ret
            best[better], best_ret[better] = elite[better, 0], top[better]
        self._last = (t, best.copy())
        return best


def bench_physics(env_id: str = "Reacher-v5", batch: int = 256, horizon: int = 25,
                  threads: Sequence[int] = (1, 2), repeats: int = 3, env_steps: int = 2000,
                  seed: int = 0) -> dict[str, float]:
    """Physics steps per second of the critic's ``mujoco.rollout`` (in process, at each thread count)
    against gymnasium stepping one env (``env.step``, ``frame_skip`` physics steps each) of ``env_id``.

    Each rollout measurement plays ``batch`` random plans of ``horizon`` controls from the env's reset
    state (best of ``repeats``).  Returns ``{"rollout_steps_per_s_<n>thread": ..., "gym_steps_per_s":
    ..., "speedup_<n>thread": rollout / gym, "frame_skip", "batch", "horizon"}``."""
    gym = require_extra("gymnasium", "mujoco", "bench_physics")
    if batch < 1 or horizon < 1 or repeats < 1 or env_steps < 1 or not threads or min(threads) < 1:
        raise ValueError("bench_physics: batch, horizon, repeats, env_steps and threads must be >= 1")
    env = gym.make(env_id)
    env.reset(seed=seed)
    base = env.unwrapped
    fs = int(base.frame_skip)
    s0 = get_state(base.model, base.data)
    rng = np.random.default_rng(seed)
    lo, hi = ctrl_bounds(base.model)
    controls = rng.uniform(lo, hi, size=(batch, horizon, len(lo)))
    out: dict[str, float] = {"frame_skip": float(fs), "batch": float(batch), "horizon": float(horizon)}
    for n in threads:
        critic = MujocoCritic(base.model, lambda s, u: np.zeros(u.shape[:2]), horizon, fs, n)
        critic.rollout(s0[None].repeat(batch, 0), controls)  # pool start-up outside the timing
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            critic.rollout(s0[None].repeat(batch, 0), controls)
            best = min(best, time.perf_counter() - t0)
        out[f"rollout_steps_per_s_{n}thread"] = batch * horizon * fs / best
    actions = rng.uniform(lo, hi, size=(env_steps, len(lo)))
    t0 = time.perf_counter()
    for a in actions:
        base.step(a)  # the env itself, without the wrappers' checks
    out["gym_steps_per_s"] = env_steps * fs / (time.perf_counter() - t0)
    env.close()
    for n in threads:
        out[f"speedup_{n}thread"] = out[f"rollout_steps_per_s_{n}thread"] / out["gym_steps_per_s"]
    return out
