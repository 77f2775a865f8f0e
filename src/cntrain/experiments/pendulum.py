"""Inverted pendulum experiment: paper Section 4.3, Tables 4-5 and Figure 6.

CNT's theta_1..3 (state -> next 25 torques, critic = 25-step return under the
batched dynamics; at test time 25 planned, 5 applied, re-planned) against SB3's
DDPG (the paper's baseline), TD3 and SAC, the gradient oracle, the true-model
CEM planner with the same 25/5 protocol (``planner25``: this design's ceiling)
and finite-horizon DP (``dp``: the optimum).  Every method is scored in
gymnasium's ``Pendulum-v1`` on the same initial states ``reset(seed=eval_seed + e)``.

    cntrain reproduce pendulum --budget quick|paper --eval-seed 10000 --episodes 100,10000

One training loop: the trainer keeps each CNT network at its best mean return over
``N_VAL_EPISODES`` closed-loop episodes in the batched dynamics (its ``val_score`` hook,
:func:`cntrain.tasks.pendulum.episode_val_score`), and its learning rate sweeps a cosine down to
``lr_final`` before every evaluation (:func:`cntrain.tasks.pendulum.chunked_cosine`).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal, cast

import numpy as np
import torch

from .._extras import require_extra
from ..baselines.gradient_oracle import train_gradient_oracle
from ..baselines.pendulum_control import CEMPlanner, DPController, RolloutPlanner
from ..core.checkpoint import save_network
from ..core.state import FitResult
from ..tasks import pendulum as task
from ..tasks.base import Task
from .common import (
    Recipe,
    Recipes,
    RunOptions,
    TrainingFields,
    derive_seed,
    explore_checks,
    fit_resumable,
    output_folder,
    preset,
    recipe_check,
    require,
    seed_check,
    training_checks,
)
from .pendulum_report import write_report

__all__ = ["PendulumConfig", "PAPER_100", "PAPER_10K", "METHODS", "BUDGETS", "RECIPES", "config_for", "run"]

PAPER_100, PAPER_10K = task.PAPER_100, task.PAPER_10K
METHODS = ("cnt", "oracle", "ddpg", "td3", "sac", "planner", "dp")

# Settings of the protocol and the baselines (not design choices of CNT).
N_VAL = 2000
"""Held-out states of the oracle's validation (mean 25-step critic)."""
N_VAL_EPISODES = 500
"""Simulated closed-loop validation episodes that keep each CNT network (reset-like starts)."""
SB3_STEPS = 20_000
"""Environment steps of DDPG/TD3/SAC (rl-baselines3-zoo)."""
PLANNER_POPULATION, PLANNER_ITERATIONS = 400, 10
"""CEM samples per state and iteration, and iterations per query (true-model planner)."""
PLANNER_EPISODES = 1000
"""The planner is scored on at most this many of the episodes (it is slow); its row says how many."""
DP_GRID = (300, 301, 41)
"""DP grid: angles (even: 0 and pi on the grid), speeds, torque levels."""
ROLLOUT_CANDIDATES, ROLLOUT_SIGMA = 256, 1.5
"""With --test-rollout: torque sequences scored per query, and the std (N m) of their noise."""


@dataclass
class PendulumConfig(RunOptions):
    """Inverted pendulum (paper Section 4.3, Tables 4-5); defaults: the paper's design and budget.

    ``--budget quick`` swaps in the short preset (``BUDGETS``) and ``--recipe recommended`` the
    beyond-paper recipe (``RECIPES``) before other flags apply."""

    out: Path = Path("runs/pendulum")
    """Output folder for results.json, table.md, plots, config.json, checkpoints/."""
    recipe: Recipe = "paper"
    """paper: the paper's design; recommended: the README's beyond-paper recipe (``RECIPES``:
    exploration noise, best of 4 draws, energy terminal value), set before other flags."""
    eval_seed: int = 10_000
    """Episode e starts from env.reset(seed=eval_seed + e), the same for every method."""
    episodes: tuple[int, ...] = (100, 10_000)
    """Episode counts to report (paper: 100 for Table 4, 10,000 for Table 5)."""
    methods: tuple[str, ...] = METHODS
    """Methods to run, from: cnt oracle ddpg td3 sac planner dp (planner: row planner<horizon>)."""
    hidden: tuple[int, ...] = (30, 30, 30)
    """Hidden ReLU widths (paper: three layers of 30)."""
    horizon: int = 25
    """Torques per network output (paper: 25)."""
    apply: int = 5
    """Torques applied before re-planning at test time (paper: 5)."""
    n_networks: int = 3
    """Networks trained together (paper: 3)."""
    batch_size: int = 256
    """States per step."""
    lr: float = 1e-3
    """Adam learning rate (the peak of every cosine sweep)."""
    lr_final: float = 5e-5
    """Learning rate at the end of every eval_every chunk (cosine decay; tasks.pendulum.chunked_cosine)."""
    max_steps: int = 60_000
    """Training steps for CNT and the oracle."""
    eval_every: int = 2500
    """Steps between validations (closed-loop simulated episodes for CNT)."""
    selection: Literal["random", "best", "ensemble"] = "best"
    """Network kept for inference ("chosen"): best validation return, random (paper) or the
    output average of all networks (row ensemble_average)."""
    explore_sigma: float = 0.0
    """Beyond the paper: CNT's critic scores every planned torque plus Gaussian noise of this std
    (N m; the dynamics clip to [-2, 2]) and Eq. 2-3 pull toward those scored plans (0: off)."""
    explore_samples: int = 1
    """Beyond the paper, with --explore-sigma: noise draws per network and step; the best-scoring
    draw stands for the network in Eq. 1-3 (1: one draw)."""
    terminal_value: Literal["none", "energy"] = "none"
    """Beyond the paper: energy adds minus the plan's end-state energy deficit, -max(0, -E), to the
    critic (tasks.pendulum.energy_deficit_value); none: the paper's 25-step return."""
    terminal_weight: float = 1.0
    """Factor on the terminal value in the critic."""
    test_rollout: bool = False
    """Beyond the paper: also fly each CNT network inside the rollout algorithm, which uses the true
    model at test time (baselines.pendulum_control.RolloutPlanner; rows thetaK_rollout)."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {
        "max_steps": 40_000,
        "eval_every": 2000,
        "episodes": (100,),
        "methods": ("cnt", "oracle", "planner", "dp"),
    },
}

# Beyond the paper (README, docs/pendulum.md): the critic scores the best of 4 noisy draws
# (std 0.3 N m) of every plan and charges it 100 x the energy its end state lacks to reach
# the top; at the quick budget in 24k steps, the time that one draw takes in 40k.
_ENERGY = {"explore_sigma": 0.3, "explore_samples": 4, "terminal_value": "energy", "terminal_weight": 100.0}
RECIPES: Recipes = {
    "paper": {"paper": {}, "quick": {}},
    "recommended": {"paper": dict(_ENERGY), "quick": {**_ENERGY, "max_steps": 24_000}},
}


def config_for(budget: str, recipe: str = "paper", **overrides: Any) -> PendulumConfig:
    """The preset of ``budget``, then ``recipe``'s settings for that budget, then ``overrides``."""
    cfg: PendulumConfig = preset(PendulumConfig, BUDGETS, budget, RECIPES, recipe, **overrides)
    return cfg


def validate(cfg: PendulumConfig) -> None:
    """Raise ``ValueError`` naming the flag of the first bad setting, or
    :class:`~cntrain.MissingExtraError` naming the extra a method needs, before any work."""
    unknown = sorted(set(cfg.methods) - set(METHODS))
    # the shared training checks; the pendulum has no patience (the episodes decide what is kept)
    shared = cast(TrainingFields, SimpleNamespace(**dataclasses.asdict(cfg), patience=None))
    require(cfg.budget, BUDGETS, [
        recipe_check(cfg.recipe, RECIPES),
        (not unknown, f"--methods: unknown {unknown}; choose from {' '.join(METHODS)}"),
        (len(cfg.methods) >= 1, "--methods needs at least one method"),
        (len(cfg.episodes) >= 1 and min(cfg.episodes) >= 1, "--episodes needs counts >= 1"),
        seed_check(cfg.seed),
        seed_check(cfg.eval_seed, max(cfg.episodes, default=1), "--eval-seed"),  # episode e: eval_seed + e
        (cfg.horizon >= 1 and 1 <= cfg.apply <= cfg.horizon and 200 % cfg.apply == 0,
         "--apply must be in [1, horizon] and divide the 200-step episode"),
        *training_checks(shared),
        *explore_checks(cfg.explore_sigma, cfg.explore_samples),
        (cfg.terminal_value in ("none", "energy"), "--terminal-value must be none or energy"),
        (cfg.terminal_weight > 0 and np.isfinite(cfg.terminal_weight), "--terminal-weight must be > 0"),
    ])
    if {"ddpg", "td3", "sac"} & set(cfg.methods):
        require_extra("stable_baselines3", "paper", "the DDPG / TD3 / SAC rows of cntrain reproduce "
                      "pendulum")


def pendulum_task(cfg: PendulumConfig) -> Task:
    """The task this configuration trains on (:func:`cntrain.tasks.pendulum.task`)."""
    weight = cfg.terminal_weight if cfg.terminal_value == "energy" else 0.0
    return task.task(cfg.hidden, cfg.horizon, cfg.apply, weight, eval_seed=cfg.eval_seed)


def _tb(out: Path, name: str) -> Path | None:
    """TensorBoard folder of a training run, where tensorboard is installed (``cntrain[tensorboard]``)."""
    return out / "tb" / name if importlib.util.find_spec("tensorboard") is not None else None


def train_cnt(cfg: PendulumConfig, t: Task, x_val: torch.Tensor) -> FitResult:
    """CNT, one ``fit``: every ``eval_every`` steps each network flies ``N_VAL_EPISODES``
    closed-loop episodes in the batched dynamics from reset-like starts (a validation seed,
    not the evaluation seeds) and is kept at its best mean return; ``selection`` then picks the
    inference network.  The trainer's state is checkpointed to ``checkpoints/cnt.pt``, which
    ``--resume`` continues from; Ctrl-C leaves it there."""
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, "pendulum_val_episodes"))
    x0 = task.reset_states(N_VAL_EPISODES, gen)
    trainer = t.trainer(
        n_networks=cfg.n_networks, selection=cfg.selection, quiet=cfg.quiet, log_dir=_tb(cfg.out, "cnt"),
        lr=cfg.lr, batch_size=cfg.batch_size, seed=cfg.seed, lr_final=cfg.lr_final,
        lr_schedule=task.chunked_cosine(cfg.lr, cfg.lr_final, cfg.eval_every, cfg.max_steps),
        explore_sigma=cfg.explore_sigma, explore_samples=cfg.explore_samples,
        val_score=task.episode_val_score(x0, cfg.apply), task={"kind": "pendulum"},
    )
    ck = cfg.out / "checkpoints" / "cnt.pt"
    return fit_resumable(trainer, t.sample, ck, cfg.resume, cfg.eval_every * 5, max_steps=cfg.max_steps,
                         val_inputs=x_val, eval_every=cfg.eval_every, patience=None)


def _selection_record(res: FitResult) -> dict[str, Any]:
    """Per evaluation step each network's simulated validation return, and where each was kept."""
    h = res.history
    per_net = [[row[i] for row in h.val_score] for i in range(len(res.networks))]
    return {"steps": list(h.step), "sim_returns": [list(r) for r in h.val_score],
            "kept_step": [h.step[col.index(max(col))] for col in per_net],
            "kept_sim_return": list(res.best_val)}


def _train(cfg: PendulumConfig, t: Task) -> dict[str, Any]:
    """Train CNT and the oracle (as configured); returns networks, histories, wall times.

    Both maximise the same score, the task's critic: CNT only ranks it, the oracle
    backpropagates through it."""
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, "pendulum_val_states"))
    x_val = t.sample(N_VAL, gen)
    got: dict[str, Any] = {"curves": {}, "wall_s": {}, "selection": None}
    if "cnt" in cfg.methods:
        res = train_cnt(cfg, t, x_val)
        got["cnt"], got["wall_s"]["cnt"], got["selection"] = res, res.wall_s, _selection_record(res)
        save_network(cfg.out / "checkpoints" / "policy.pt", res.network, kind="pendulum",
                     networks=res.networks, chosen=res.chosen, selection=cfg.selection,
                     config=dataclasses.asdict(cfg))
        for i in range(cfg.n_networks):
            got["curves"][f"theta{i + 1}"] = (res.history.samples, [r[i] for r in res.history.val_score])
    if "oracle" in cfg.methods:
        orc = train_gradient_oracle(
            t.make_network, t.sample, t.critic, max_steps=cfg.max_steps, val_inputs=x_val,
            eval_every=cfg.eval_every, quiet=cfg.quiet, log_dir=_tb(cfg.out, "oracle"), lr=cfg.lr,
            batch_size=cfg.batch_size, seed=cfg.seed, lr_schedule="cosine", lr_final=cfg.lr_final,
        )
        save_network(cfg.out / "checkpoints" / "oracle.pt", orc.network, kind="pendulum",
                     history=orc.history.to_dict(),
                     config=dataclasses.asdict(cfg))
        got["oracle"], got["wall_s"]["oracle"] = orc.network, orc.wall_s
        got["curves"]["oracle"] = (orc.history.samples, [r[0] for r in orc.history.val_score])
    return got


def _controllers(cfg: PendulumConfig, trained: dict[str, Any], dp: DPController | None
                 ) -> dict[str, tuple[task.Planner, int]]:
    """Every row as ``(planner, apply)``; SB3 models are trained here (zoo settings)."""
    ctl: dict[str, tuple[task.Planner, int]] = {}
    if "cnt" in trained:
        res: FitResult = trained["cnt"]
        for i, net in enumerate(res.networks):
            ctl[f"theta{i + 1}"] = (task.network_planner(net), cfg.apply)
        if cfg.selection == "ensemble":
            ctl["ensemble_average"] = (task.network_planner(res.network), cfg.apply)
        if cfg.test_rollout:
            for i, net in enumerate(res.networks):
                rollout = RolloutPlanner(task.network_planner(net), cfg.apply, ROLLOUT_CANDIDATES,
                                         ROLLOUT_SIGMA, cfg.apply, seed=cfg.seed)
                ctl[f"theta{i + 1}_rollout"] = (rollout, cfg.apply)
    if "oracle" in trained:
        ctl["oracle"] = (task.network_planner(trained["oracle"]), cfg.apply)
    for algo in ("ddpg", "td3", "sac"):
        if algo in cfg.methods:
            from ..baselines.sb3 import sb3_planner, train_sb3

            model, trained["wall_s"][algo] = train_sb3(
                algo, seed=cfg.seed, steps=SB3_STEPS, save=cfg.out / "checkpoints" / f"{algo}.zip")
            ctl[algo] = (sb3_planner(model), 1)
    if "planner" in cfg.methods:
        elites = max(2, PLANNER_POPULATION // 10)
        cem = CEMPlanner(cfg.horizon, PLANNER_POPULATION, elites, PLANNER_ITERATIONS, cfg.seed)
        ctl[f"planner{cfg.horizon}"] = (cem, cfg.apply)
    if dp is not None:
        ctl["dp"] = (dp, 1)
    return ctl


def run(cfg: PendulumConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    validate(cfg)
    with output_folder(cfg) as t0:
        (cfg.out / "checkpoints").mkdir(exist_ok=True)
        t = pendulum_task(cfg)
        t_dp = time.perf_counter()
        dp = DPController(*DP_GRID) if "dp" in cfg.methods else None
        t_dp = time.perf_counter() - t_dp
        trained = _train(cfg, t)
        if dp is not None:
            trained["wall_s"]["dp"] = t_dp
        n_max = max(cfg.episodes)
        returns: dict[str, np.ndarray] = {}
        for name, (planner, apply) in _controllers(cfg, trained, dp).items():
            n = min(n_max, PLANNER_EPISODES) if name.startswith("planner") else n_max
            seeds = range(cfg.eval_seed, cfg.eval_seed + n)
            returns[name] = task.run_episodes(planner, seeds, apply=apply)[0]
        return write_report(cfg, trained, returns, t0)
