"""``cntrain bench pendulum``: critic throughput and time-to-quality (issue 4, paper Section 4.3).

(a) ``batched_steps_per_s``: pendulum steps per second of the batched torch
dynamics inside the CNT critic (``[3, 256, 25]`` torque plans per call) against
``gym_steps_per_s``, gymnasium's ``Pendulum-v1`` stepped one env at a time.
(b) ``cnt_time_to_150_s`` / ``ddpg_time_to_150_s``: training wall seconds until the
100-episode mean return (reset seeds ``eval_seed..eval_seed+99``) reaches -150, for
CNT (the quick-budget recipe, networks kept by simulated episodes) and SB3 DDPG (zoo settings).  The
evaluations themselves are not counted; ``None`` means the budget ran out first.  With several
training ``seeds`` both methods are trained once per seed; the two headline keys are then the
lower median over the seeds (a seed that never reaches the target counts as slowest) and
``*_by_seed`` lists every seed's time.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from .core.trainer import CollaborativeTrainer
from .experiments.common import derive_seed, explore_checks
from .tasks import pendulum as task

__all__ = ["bench_pendulum", "lower_median"]

# The quick budget of ``cntrain reproduce pendulum`` (paper recipe): steps, evaluation period,
# validation episodes, Adam's cosine sweeps from LR to LR_FINAL, batch, 25 planned / 5 applied.
QUICK_STEPS, EVAL_EVERY, VAL_EPISODES = 40_000, 2000, 500
LR, LR_FINAL, BATCH, APPLY = 1e-3, 5e-5, 256, 5


def _throughput(seconds: float) -> tuple[float, float]:
    import gymnasium as gym

    critic = task.make_critic()
    x = task.sample_states(256, torch.Generator().manual_seed(0))
    y = torch.rand(3, 256, 25) * 4 - 2
    critic(x, y)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        critic(x, y)
        calls += 1
    batched = calls * y.numel() / (time.perf_counter() - t0)
    env = gym.make("Pendulum-v1")
    env.reset(seed=0)
    u = np.zeros(1, dtype=np.float32)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(u)
        steps += 1
    return batched, steps / (time.perf_counter() - t0)


def _mean100(planner: task.Planner, apply: int, eval_seed: int) -> float:
    return float(task.run_episodes(planner, range(eval_seed, eval_seed + 100), apply=apply)[0].mean())


def _cnt_time(target: float, eval_seed: int, seed: int, explore_sigma: float = 0.0, explore_samples: int = 1
              ) -> tuple[float | None, list[list[float]]]:
    """The quick-budget recipe of ``cntrain reproduce pendulum``: each network kept at its best
    return over simulated validation episodes (the trainer's ``val_score``); after every
    evaluation period the network chosen so far is scored in the real env.  The clock counts
    training and that selection, not the real-env scoring.  ``explore_sigma`` /
    ``explore_samples``: the trainer's exploration noise and its draws per network (beyond the
    paper; 0 / 1 = the paper's recipe)."""
    t = task.task()
    gen = torch.Generator().manual_seed(derive_seed(seed, "pendulum_val_episodes"))
    x0 = task.reset_states(VAL_EPISODES, gen)
    trainer = CollaborativeTrainer(
        t.make_network, t.critic, lr=LR, batch_size=BATCH, seed=seed, lr_final=LR_FINAL,
        lr_schedule=task.chunked_cosine(LR, LR_FINAL, EVAL_EVERY, QUICK_STEPS), quiet=True,
        selection="best", val_score=task.episode_val_score(x0, APPLY), explore_sigma=explore_sigma,
        explore_samples=explore_samples,
    )
    x_val = x0  # unused: val_score scores the networks
    trace: list[list[float]] = []
    spent = 0.0  # real-env scoring seconds, taken off the clock
    t0 = time.perf_counter()
    for stop in range(EVAL_EVERY, QUICK_STEPS + 1, EVAL_EVERY):
        res = trainer.fit(t.sample, max_steps=stop, val_inputs=x_val, eval_every=EVAL_EVERY, patience=None)
        t_eval = time.perf_counter()
        mean = _mean100(task.network_planner(res.network), APPLY, eval_seed)
        trace.append([t_eval - t0 - spent, mean])
        spent += time.perf_counter() - t_eval
        if mean >= target:
            return trace[-1][0], trace
    return None, trace


def _ddpg_time(target: float, eval_seed: int, every: int, seed: int
               ) -> tuple[float | None, list[list[float]]]:
    from .baselines.sb3 import sb3_planner, train_sb3

    trace: list[list[float]] = []
    spent = [0.0]  # evaluation seconds, taken off the training clock
    t0 = time.perf_counter()

    def check(model: Any, steps: int) -> bool:
        t_eval = time.perf_counter()
        mean = _mean100(sb3_planner(model), 1, eval_seed)
        trace.append([t_eval - t0 - spent[0], mean])
        spent[0] += time.perf_counter() - t_eval
        return mean >= target

    train_sb3("ddpg", seed=seed, callback=(every, check))
    hit = [t for t, m in trace if m >= target]
    return (hit[0] if hit else None), trace


def lower_median(times: list[float | None]) -> float | None:
    """The lower median of per-seed times, ``None`` (target never reached) ranking slowest."""
    ordered = sorted(t for t in times if t is not None) + [None] * sum(t is None for t in times)
    return ordered[(len(ordered) - 1) // 2]


def bench_pendulum(
    target: float = -150.0,
    eval_seed: int = 10_000,
    seconds: float = 3.0,
    ddpg_every: int = 1000,
    seeds: tuple[int, ...] = (0,),
    explore_sigma: float = 0.0,
    explore_samples: int = 1,
) -> dict[str, Any]:
    """One JSON-able dict with the keys of issue 4, section 5, plus the traces.
    ``explore_sigma``: CNT's exploration noise (N m; beyond the paper, 0 = off);
    ``explore_samples``: its draws per network, the best scored standing for it (1 = one draw)."""
    if not seeds:
        raise ValueError("bench_pendulum needs at least one training seed")
    for ok, message in explore_checks(explore_sigma, explore_samples):
        if not ok:
            raise ValueError(f"{message}, got {explore_sigma!r} / {explore_samples!r}")
    batched, gym_rate = _throughput(seconds)
    cnt = [_cnt_time(target, eval_seed, s, explore_sigma, explore_samples) for s in seeds]
    ddpg = [_ddpg_time(target, eval_seed, ddpg_every, s) for s in seeds]
    return {
        "batched_steps_per_s": batched,
        "gym_steps_per_s": gym_rate,
        "critic_speedup": batched / gym_rate,
        "cnt_time_to_150_s": lower_median([t for t, _ in cnt]),
        "ddpg_time_to_150_s": lower_median([t for t, _ in ddpg]),
        "target": target,
        "seeds": list(seeds),
        "cnt_explore_sigma": explore_sigma,
        "cnt_explore_samples": explore_samples,
        "cnt_time_to_150_s_by_seed": [t for t, _ in cnt],
        "ddpg_time_to_150_s_by_seed": [t for t, _ in ddpg],
        "torch_threads": torch.get_num_threads(),
        "cnt_trace_wall_s_mean100": [tr for _, tr in cnt],
        "ddpg_trace_wall_s_mean100": [tr for _, tr in ddpg],
    }
