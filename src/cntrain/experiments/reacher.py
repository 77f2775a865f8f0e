"""Reacher experiment (beyond the paper): the pendulum's protocol (Section 4.3) on MuJoCo's ``Reacher-v5``.

CNT's theta_1..3 map an observation to the next ``horizon`` controls (bounded to ``ctrlrange`` inside
the network); the critic is the ``horizon``-step return of each plan, rolled out by ``mujoco.rollout``
on gymnasium's own model (:mod:`cntrain.tasks.mujoco`).  At test time ``horizon`` are planned,
``apply`` executed in the real gymnasium env, then re-planned.  Against SB3's SAC and TD3 (one
control per step) and ``planner``: true-model CEM over the same critic and protocol (the ceiling of
the design).  Every method is scored on the same episodes ``reset(seed=eval_seed + e)``.

    cntrain reproduce reacher --budget quick|paper

Each CNT network is kept at its best mean return over ``val_episodes`` simulated closed-loop
episodes from reset-like starts (a validation seed, not the evaluation seeds).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal, cast

import numpy as np
import torch

from .._extras import require_extra
from ..core.checkpoint import save_network
from ..core.state import FitResult
from ..core.trainer import CollaborativeTrainer
from ..nets import Affine
from ..tasks import mujoco as mjc
from ..tasks import mujoco_reacher as reacher
from ..tasks.pendulum import chunked_cosine
from .common import (
    RunOptions,
    TrainingFields,
    derive_seed,
    explore_checks,
    fit_resumable,
    output_folder,
    preset,
    require,
    seed_check,
    training_checks,
)

__all__ = ["ReacherConfig", "METHODS", "BUDGETS", "SB3_HYPERPARAMS", "config_for", "validate", "run"]

METHODS = ("cnt", "sac", "td3", "planner")

SB3_HYPERPARAMS: dict[str, dict[str, Any]] = {
    # rl-baselines3-zoo has no Reacher entry for SAC or TD3; its MuJoCo defaults (sac.yml
    # "mujoco-defaults": SB3's defaults with learning_starts 10000; td3.yml's convention: Gaussian
    # action noise 0.1) with learning_starts from the config, so a short budget still learns.
    "sac": {},
    "td3": {"noise_std": 0.1},
}
SB3_CURVE_POINTS = 8
"""Evaluations of each SB3 run's learning curve (simulated validation episodes; their time is
subtracted from the training wall time)."""


@dataclass
class ReacherConfig(RunOptions):
    """Reacher-v5 with the pendulum's protocol (beyond the paper); defaults: the ``paper`` budget
    (34 minutes on one core here), ``--budget quick`` (``BUDGETS``) under 10 minutes."""

    out: Path = Path("runs/reacher")
    """Output folder for results.json, table.md, plots, config.json, checkpoints/."""
    eval_seed: int = 10_000
    """Episode e starts from env.reset(seed=eval_seed + e), the same for every method."""
    episodes: int = 100
    """Evaluation episodes per method."""
    methods: tuple[str, ...] = METHODS
    """Methods to run, from: cnt sac td3 planner."""
    hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden ReLU widths of the CNT policy (tuned on validation: docs/reacher.md)."""
    horizon: int = 10
    """Controls per network output (planned steps)."""
    apply: int = 5
    """Controls executed before re-planning at test time (CNT and planner)."""
    n_networks: int = 3
    """Networks trained together (paper: 3)."""
    batch_size: int = 32
    """States per step."""
    lr: float = 1e-3
    """Adam learning rate (the peak of every cosine sweep; tuned on validation: docs/reacher.md)."""
    lr_final: float = 1e-4
    """Learning rate at the end of every eval_every chunk (tasks.pendulum.chunked_cosine)."""
    max_steps: int = 12_000
    """CNT training steps."""
    eval_every: int = 1500
    """Steps between validations (simulated closed-loop episodes)."""
    selection: Literal["random", "best", "ensemble"] = "best"
    """Network kept for inference ("chosen"): best validation return, random (paper) or average."""
    explore_sigma: float = 0.05
    """The critic scores every planned control plus Gaussian noise of this std (0: off, the paper; tuned
    on validation: docs/reacher.md)."""
    explore_samples: int = 1
    """Noise draws per network and step; the best-scoring draw stands for the network in Eq. 1-3."""
    terminal_weight: float = 10.0
    """The critic adds -terminal_weight x the fingertip's distance at the plan's end (as if held there
    that many more steps; tasks.mujoco_reacher.distance_value), for CNT and planner alike; 0: the plain
    horizon-step return, under which a short plan barely pays for moving (docs/reacher.md)."""
    reset_fraction: float = 0.0
    """Share of training states drawn as Reacher's reset draws them; the rest anywhere in reach (0: all
    anywhere, tuned on validation: docs/reacher.md; the first runs used 0.5)."""
    val_episodes: int = 50
    """Simulated closed-loop episodes that keep each CNT network (reset-like starts)."""
    threads: int = 1
    """Threads of mujoco.rollout in the critic (training and planner)."""
    sb3_steps: int = 30_000
    """Environment steps of SAC and TD3."""
    sb3_learning_starts: int = 5000
    """Random-action steps before SAC / TD3 start learning (zoo MuJoCo default: 10000)."""
    planner_population: int = 128
    """CEM plans per state and iteration (planner row)."""
    planner_iterations: int = 4
    """CEM iterations per query (warm-started from the previous plan)."""
    planner_std: float = 0.15
    """CEM's initial std of every control, in half ctrlranges (large ones pay the control cost)."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {"max_steps": 2400, "eval_every": 600, "val_episodes": 20, "sb3_steps": 6000,
              "sb3_learning_starts": 1000, "planner_population": 32, "planner_iterations": 3},
}


def config_for(budget: str, **overrides: Any) -> ReacherConfig:
    """The preset of ``budget``, then ``overrides``."""
    cfg: ReacherConfig = preset(ReacherConfig, BUDGETS, budget, **overrides)
    return cfg


def validate(cfg: ReacherConfig) -> None:
    """Raise ``ValueError`` naming the flag of the first bad setting, or
    :class:`~cntrain.MissingExtraError` naming the extra a method needs, before any work."""
    unknown = sorted(set(cfg.methods) - set(METHODS))
    shared = cast(TrainingFields, SimpleNamespace(**dataclasses.asdict(cfg), patience=None))
    require(cfg.budget, BUDGETS, [
        (not unknown, f"--methods: unknown {unknown}; choose from {' '.join(METHODS)}"),
        (len(cfg.methods) >= 1, "--methods needs at least one method"),
        (cfg.episodes >= 1, "--episodes must be >= 1"),
        seed_check(cfg.seed),
        seed_check(cfg.eval_seed, cfg.episodes, "--eval-seed"),
        (cfg.horizon >= 1, "--horizon must be >= 1"),
        (1 <= cfg.apply <= cfg.horizon, "--apply must be in [1, horizon]"),
        *training_checks(shared),
        (cfg.selection in ("random", "best", "ensemble"), "--selection must be random, best or ensemble"),
        *explore_checks(cfg.explore_sigma, cfg.explore_samples),
        (0 <= cfg.reset_fraction <= 1, "--reset-fraction must be in [0, 1]"),
        (cfg.terminal_weight >= 0 and np.isfinite(cfg.terminal_weight), "--terminal-weight must be >= 0"),
        (cfg.val_episodes >= 1, "--val-episodes must be >= 1"),
        (cfg.threads >= 1, "--threads must be >= 1"),
        (cfg.sb3_steps >= 1, "--sb3-steps must be >= 1"),
        (0 <= cfg.sb3_learning_starts < cfg.sb3_steps, "--sb3-learning-starts must be in [0, sb3-steps)"),
        (cfg.planner_population >= 4, "--planner-population must be >= 4"),
        (cfg.planner_iterations >= 1, "--planner-iterations must be >= 1"),
        (cfg.planner_std > 0 and np.isfinite(cfg.planner_std), "--planner-std must be > 0"),
    ])
    require_extra("mujoco", "mujoco", "cntrain reproduce reacher")
    require_extra("gymnasium.envs.mujoco", "mujoco", "cntrain reproduce reacher")
    if {"sac", "td3"} & set(cfg.methods):
        require_extra("stable_baselines3", "paper", "the SAC / TD3 rows of cntrain reproduce reacher")


def make_network(cfg: ReacherConfig, critic: mjc.MujocoCritic) -> torch.nn.Sequential:
    """The CNT policy: fixed input scaling (``OBS_SCALE``), the ReLU MLP, ``ctrlrange``-bounded output."""
    policy = mjc.make_policy(reacher.OBS_DIM, cfg.hidden, cfg.horizon, critic.low, critic.high)
    return torch.nn.Sequential(Affine(list(reacher.OBS_SCALE)), *policy)


def train_cnt(cfg: ReacherConfig, critic: mjc.MujocoCritic, val_states: np.ndarray) -> FitResult:
    """CNT, one ``fit`` checkpointed to ``checkpoints/cnt.pt`` (``--resume`` continues it); every
    ``eval_every`` steps each network flies the simulated validation episodes and is kept at its best."""
    sample = reacher.sampler(cfg.reset_fraction)
    x_val = torch.as_tensor(reacher.observe(val_states), dtype=torch.float32)
    trainer = CollaborativeTrainer(
        lambda: make_network(cfg, critic), critic, n_networks=cfg.n_networks, lr=cfg.lr,
        batch_size=cfg.batch_size, seed=cfg.seed, lr_final=cfg.lr_final, selection=cfg.selection,
        lr_schedule=chunked_cosine(cfg.lr, cfg.lr_final, cfg.eval_every, cfg.max_steps), quiet=cfg.quiet,
        explore_sigma=cfg.explore_sigma, explore_samples=cfg.explore_samples, task={"kind": "reacher"},
        val_score=reacher.episode_val_score(critic, val_states, cfg.apply),
    )
    ck = cfg.out / "checkpoints" / "cnt.pt"
    return fit_resumable(trainer, sample, ck, cfg.resume, cfg.eval_every * 4, max_steps=cfg.max_steps,
                         val_inputs=x_val, eval_every=cfg.eval_every, patience=None)


def train_sb3(cfg: ReacherConfig, algo: Literal["sac", "td3"], critic: mjc.MujocoCritic,
              val_states: np.ndarray) -> tuple[Any, float, tuple[list[float], list[float], list[float]]]:
    """SAC or TD3 on ``Reacher-v5`` (:data:`SB3_HYPERPARAMS`); returns (model, training wall s without
    the curve's evaluations, curve (env steps, wall s, mean simulated validation return))."""
    require_extra("gymnasium", "mujoco", "cntrain reproduce reacher")
    from ..baselines import sb3

    hp = {**SB3_HYPERPARAMS[algo], "learning_starts": cfg.sb3_learning_starts}
    curve: tuple[list[float], list[float], list[float]] = ([], [], [])
    spent = [0.0]  # seconds inside the curve's evaluations
    start = time.perf_counter()

    def evaluate(m: Any, steps: int) -> bool:
        t = time.perf_counter()
        ret = reacher.simulate_episodes(critic, sb3_planner(m), val_states, 1)
        curve[0].append(float(steps))
        curve[1].append(t - start - spent[0])
        curve[2].append(float(ret.mean()))
        spent[0] += time.perf_counter() - t
        return False

    every = max(1, cfg.sb3_steps // SB3_CURVE_POINTS)
    model, wall = sb3.train_sb3(algo, cfg.seed, cfg.sb3_steps, save=cfg.out / "checkpoints" / f"{algo}.zip",
                                callback=(every, evaluate), env_id=reacher.ENV_ID, hyperparameters=hp)
    wall -= spent[0]
    return model, wall, curve


def sb3_planner(model: Any) -> reacher.Planner:
    """Deterministic SB3 actions as a one-step planner: ``[E, 10] -> [E, 2]`` (flown with apply=1)."""

    def plan(obs: np.ndarray, t: int) -> np.ndarray:
        del t
        action, _ = model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float64).reshape(len(obs), 2)

    return plan


def run(cfg: ReacherConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    validate(cfg)
    from .reacher_report import write_report

    with output_folder(cfg) as t0:
        (cfg.out / "checkpoints").mkdir(exist_ok=True)
        critic = reacher.make_critic(cfg.horizon, cfg.threads, terminal_weight=cfg.terminal_weight)
        gen = torch.Generator().manual_seed(derive_seed(cfg.seed, "val_inputs"))
        val_states = reacher.sample_states(cfg.val_episodes, gen, reset_fraction=1.0)
        seeds = range(cfg.eval_seed, cfg.eval_seed + cfg.episodes)
        rows: dict[str, np.ndarray] = {}
        wall: dict[str, float] = {}
        cpu: dict[str, float] = {}  # CPU seconds of this process (the machine may be shared)
        curves: dict[str, tuple[list[float], list[float]]] = {}  # name -> (wall s, val return)
        chosen = None
        if "cnt" in cfg.methods:
            c0 = time.process_time()
            res = train_cnt(cfg, critic, val_states)
            wall["cnt"], cpu["cnt"], chosen = res.wall_s, time.process_time() - c0, res.chosen
            save_network(cfg.out / "checkpoints" / "policy.pt", res.network, kind="reacher",
                         networks=res.networks, chosen=res.chosen, selection=cfg.selection,
                         config=dataclasses.asdict(cfg))
            h = res.history
            for i, net in enumerate(res.networks):
                curves[f"theta{i + 1}"] = (list(h.wall_s), [r[i] for r in h.val_score])
                rows[f"theta{i + 1}"] = reacher.run_episodes(reacher.network_planner(net), seeds, cfg.apply)
            if cfg.selection == "ensemble":
                rows["ensemble_average"] = reacher.run_episodes(
                    reacher.network_planner(res.network), seeds, cfg.apply)
        for algo in ("sac", "td3"):
            if algo in cfg.methods:
                c0 = time.process_time()
                model, wall[algo], (_, w, v) = train_sb3(cfg, algo, critic, val_states)
                cpu[algo] = time.process_time() - c0
                curves[algo] = (w, v)
                rows[algo] = reacher.run_episodes(sb3_planner(model), seeds, 1)
        planner_s = None
        if "planner" in cfg.methods:
            cem = mjc.CEMPlanner(critic, cfg.planner_population, max(2, cfg.planner_population // 8),
                                 cfg.planner_iterations, seed=cfg.seed, init_std=cfg.planner_std)
            t_plan, c0 = time.perf_counter(), time.process_time()
            rows["planner"] = reacher.run_episodes(cem, seeds, cfg.apply)
            planner_s, cpu["planner"] = time.perf_counter() - t_plan, time.process_time() - c0
        return write_report(cfg, rows, wall, cpu, curves, chosen, planner_s, t0)
