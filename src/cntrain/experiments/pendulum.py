"""Inverted pendulum experiment: paper Section 4.3, Tables 4-5 and Figure 6.

CNT's theta_1..3 (state -> next 25 torques, critic = 25-step return under the
batched dynamics; at test time 25 planned, 5 applied, re-planned) against SB3's
DDPG (the paper's baseline), TD3 and SAC, the gradient oracle, the true-model
CEM planner with the same 25/5 protocol (``planner25``: this design's ceiling)
and finite-horizon DP (``dp``: the optimum).  Every method is scored in
gymnasium's ``Pendulum-v1`` on the same initial states ``reset(seed=eval_seed + e)``.

    cntrain reproduce pendulum --budget quick|paper --eval-seed 10000 --episodes 100,10000
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from .. import __version__
from ..baselines.gradient_oracle import train_gradient_oracle
from ..baselines.pendulum_control import CEMPlanner, DPController, RolloutPlanner
from ..core.checkpoint import FORMAT, VERSION, atomic_save, atomic_write_text, load
from ..core.trainer import CollaborativeTrainer
from ..tasks import pendulum as task
from .common import (
    Recipe,
    Recipes,
    explore_checks,
    machine,
    plot_curves,
    prepare_out,
    preset,
    recipe_check,
    write_json,
)

__all__ = ["PendulumConfig", "PAPER_100", "PAPER_10K", "METHODS", "RECIPES", "config_for", "run",
           "fit_selecting_by_episodes", "cnt_schedule_steps"]

Budget = Literal["quick", "paper"]
METHODS = ("cnt", "oracle", "ddpg", "td3", "sac", "planner", "dp")

# Paper Table 4 (best 100-episode window) and Table 5 (10,000 episodes), Pendulum-v0.
PAPER_100 = {
    "ddpg": {"mean": -134.48, "std": 9.07},
    "theta1": {"mean": -136.41, "std": 93.25, "geomean": -72.051},
    "theta2": {"mean": -127.84, "std": 81.79, "geomean": -73.66},
    "theta3": {"mean": -128.32, "std": 88.72, "geomean": -53.35},
}
PAPER_10K = {
    "ddpg": {"mean": -157.48, "std": 19.07},
    "theta1": {"mean": -143.22, "std": 97.41},
    "theta2": {"mean": -145.94, "std": 86.98},
    "theta3": {"mean": -141.23, "std": 101.11},
}


@dataclass
class PendulumConfig:
    """Inverted pendulum (paper Section 4.3, Tables 4-5); defaults: the paper budget.

    ``--budget quick`` swaps in the short preset (``BUDGETS``) and ``--recipe recommended`` the
    beyond-paper recipe (``RECIPES``) before other flags apply."""

    budget: Budget = "paper"
    """quick (CNT <= 3 min on 2 CPU cores) or paper (long CNT run, all baselines)."""
    recipe: Recipe = "paper"
    """paper: the paper's design (README defaults; no beyond-paper option on); recommended: the
    README's beyond-paper recipe (``RECIPES``: exploration noise), set before other flags."""
    out: Path = Path("runs/pendulum")
    """Output folder for results.json, table.md, plots, config.json, checkpoints/."""
    seed: int = 0
    """Training seed (CNT, oracle, SB3)."""
    eval_seed: int = 10_000
    """Episode e starts from env.reset(seed=eval_seed + e), the same for every method."""
    episodes: tuple[int, ...] = (100, 10_000)
    """Episode counts to report (paper: 100 for Table 4, 10,000 for Table 5)."""
    methods: tuple[str, ...] = METHODS
    """Methods to run, from: cnt oracle ddpg td3 sac planner dp (planner: row planner<horizon>)."""
    overwrite: bool = False
    """Replace an existing output folder."""
    quiet: bool = False
    """No progress bars."""
    hidden: tuple[int, ...] = (30, 30, 30)
    """Hidden ReLU widths (paper: three layers of 30)."""
    horizon: int = 25
    """Torques per network output (paper: 25)."""
    apply: int = 5
    """Torques applied before re-planning at test time (paper: 5)."""
    n_networks: int = 3
    """Networks trained together (paper: 3)."""
    restarts: int = 1
    """Beyond the paper: train this many CNT runs with seeds seed, seed+1, ... and keep the one whose
    chosen network flies the best validation return (the same validation states for every run);
    1: the paper's single run.  The CNT training time reported is the sum over the runs.  With
    init_from every run starts from the same networks, so the seeds only change the batches."""
    batch_size: int = 256
    """States per step."""
    lr: float = 1e-3
    """Adam learning rate."""
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    """Learning-rate schedule (cosine decay to lr_final: see the ablation in docs/pendulum.md)."""
    lr_final: float = 5e-5
    """Final learning rate of the cosine schedule."""
    max_steps: int = 60_000
    """Training steps for CNT and the oracle."""
    lr_horizon: Literal["chunk", "run"] = "chunk"
    """CNT's cosine horizon: chunk = the end of the current eval_every chunk of episode selection
    (each chunk sweeps down to lr_final, from peaks that shrink as training goes on; measured best,
    see docs/pendulum.md's ablation; with select_by=critic there are no chunks: one horizon), run = one
    cosine over schedule_steps."""
    schedule_steps: int | None = None
    """With lr_horizon=run: steps over which the cosine decays (then stays at lr_final); None: max_steps."""
    eval_every: int = 2500
    """Steps between validations (mean 25-step critic on held-out states)."""
    train_speed: float = 8.0
    """Training states: th ~ U(-pi, pi), thdot ~ U(-train_speed, train_speed) (8 = the speed limit)."""
    train_states: Literal["uniform", "visited", "reset"] = "uniform"
    """uniform: only the box above.  Beyond the paper, a share mix_fraction of each batch from:
    visited = states where the current networks were queried in closed-loop simulated episodes
    after the last selection chunk (fresh reset-like starts, not the validation ones; needs
    select_by=episodes), or reset = gymnasium's start distribution (thdot ~ U(-1, 1))."""
    mix_fraction: float = 0.5
    """Share of each batch from the train_states source other than the uniform box."""
    selection: Literal["random", "best", "ensemble"] = "best"
    """Network kept for inference ("chosen"): best on validation, random (paper) or ensemble average."""
    n_val: int = 2000
    """Held-out validation states."""
    explore_sigma: float = 0.0
    """Beyond the paper: CNT's critic scores every planned torque plus Gaussian noise of this std
    (N m; the dynamics clip to [-2, 2]) and Eq. 2-3 pull toward those scored plans (0: off)."""
    explore_samples: int = 1
    """Beyond the paper, with --explore-sigma: noise draws per network and step; the critic scores
    them all and each network's best-scoring draw stands for it in Eq. 1-3 (1: one draw)."""
    rank_on: Literal["torques", "raw"] = "torques"
    """Where Eq. 1-3 act: torques (2 tanh inside the network) or raw pre-tanh outputs (ablation;
    the critic and the evaluation apply 2 tanh, checkpoints hold the raw networks)."""
    select_by: Literal["episodes", "critic"] = "episodes"
    """Keep each network at its best closed-loop return in simulated validation episodes
    (episodes), or at its best mean 25-step validation critic (critic; the trainer's default)."""
    n_val_episodes: int = 500
    """Simulated validation episodes for select_by=episodes (reset-like states, validation seed)."""
    terminal_value: Literal["none", "dp", "rollout", "learned", "energy"] = "none"
    """Beyond the paper: add a terminal value to the critic; dp = the DP grid's optimal value with
    terminal_steps_to_go steps left (model-based, needs the 2-D state grid); rollout = the return
    of the terminal_policy network flown closed loop (re-planning every apply steps) for
    terminal_steps_to_go more steps from where the plan ends; learned = a smooth MLP fitted to
    those rollout returns (tasks.pendulum.fit_value); energy = minus the end state's energy
    deficit, -max(0, -E) (tasks.pendulum.energy_deficit_value; hand-made, no model grid)."""
    terminal_policy: Path | None = None
    """With terminal_value rollout or learned: a policy.pt (or cnt.pt) of an earlier pendulum run
    whose kept network is the base controller."""
    terminal_weight: float = 1.0
    """Factor on the terminal value in the critic (1: the plain sum of return and value)."""
    energy_target: float = 0.0
    """With terminal_value energy: the energy E* the plan's end state is charged for lacking,
    -max(0, E* - E) (0: just enough to reach the top at rest; > 0 asks for a margin)."""
    init_from: Path | None = None
    """Start CNT from the networks of this checkpoint (e.g. fine-tune a 25-step policy on a new critic)."""
    terminal_steps_to_go: int = 175
    """Steps the terminal value covers after the plan (200 - horizon: the rest of an episode after
    its first plan); with rollout a multiple of apply."""
    replan_every_step: bool = True
    """Also score the CNT networks re-planning after every torque (beyond the paper: rows thetaK_replan1)."""
    test_rollout: bool = False
    """Beyond the paper: also fly each CNT network inside the rollout algorithm, which uses the true
    model at test time (baselines.pendulum_control.RolloutPlanner; rows thetaK_rollout)."""
    rollout_candidates: int = 256
    """With test_rollout: torque sequences scored per query (the network's own and noisy copies)."""
    rollout_sigma: float = 1.5
    """With test_rollout: std (N m) of the noise on the network's next torques for the other candidates."""
    sb3_dir: Path | None = None
    """Folder for the SB3 models: reuse <algo>.zip (+ .json) found there, else train and save there."""
    sb3_steps: int = 20_000
    """Environment steps for DDPG/TD3/SAC (rl-baselines3-zoo: 20,000)."""
    planner_population: int = 400
    """CEM samples per state and iteration (true-model planner)."""
    planner_iterations: int = 10
    """CEM iterations per query (true-model planner)."""
    planner_warm: bool = False
    """Beyond the paper: with planner in methods, also score the CEM planner warm-started from its
    previous plan within each episode (row planner<horizon>_warm; same samples and iterations)."""
    planner_episodes: int = 1000
    """The planner is scored on at most this many of the episodes (it is slow); its row says how many."""
    dp_grid: tuple[int, int, int] = (300, 301, 41)
    """DP grid: angles (even: 0 and pi on the grid), speeds, torque levels."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {
        "max_steps": 40_000,
        "eval_every": 2000,
        "episodes": (100,),
        "methods": ("cnt", "oracle", "planner", "dp"),
    },
}


# Beyond the paper (docs/pendulum.md, --explore-sigma): the critic scores the planned
# torques plus N(0, 0.3^2) noise; the chosen network of seeds 0-5 was then 0.5-3.2% behind
# planner25 at the quick budget, against 3.7-57.6% without (docs/results/pendulum-explore/, 2026-12-13).
# Quick: the best of 4 noise draws per network (--explore-samples 4) in 24k steps, the same
# time as one draw in 40k: chosen -136.91 on average over seeds 0-5, against -138.70 with one
# draw, better on every seed (docs/results/pendulum-explore-k/, 2026-12-18); and the critic
# charges each plan 100 x the energy its end state lacks to reach the top (--terminal-value energy):
# chosen -133.60 on average over the same seeds, better on every one by 2.0-6.1, in the same time
# (docs/results/pendulum-energy/, 2026-12-18). Paper budget: the same draws and value over its 60k
# steps, -133.95 on the mean of seeds 0-5 against the noise alone's -140.33 / -139.96 on seeds 0 / 1.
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
    if cfg.budget not in BUDGETS:
        raise ValueError(f"unknown budget {cfg.budget!r}; choose one of {sorted(BUDGETS)}")
    unknown = sorted(set(cfg.methods) - set(METHODS))
    checks = [
        recipe_check(cfg.recipe, RECIPES),
        (not unknown, f"--methods: unknown {unknown}; choose from {' '.join(METHODS)}"),
        (len(cfg.methods) >= 1, "--methods needs at least one method"),
        (len(cfg.episodes) >= 1 and min(cfg.episodes) >= 1, "--episodes needs counts >= 1"),
        (
            cfg.horizon >= 1 and 1 <= cfg.apply <= cfg.horizon and 200 % cfg.apply == 0,
            "--apply must be in [1, horizon] and divide the 200-step episode",
        ),
        (cfg.n_networks >= 2, "--n-networks must be >= 2 (paper: 3)"),
        (cfg.restarts >= 1, "--restarts must be >= 1"),
        (
            cfg.batch_size >= 1 and cfg.max_steps >= 1 and cfg.eval_every >= 1,
            "--batch-size, --max-steps and --eval-every must be >= 1",
        ),
        (
            cfg.lr > 0 and math.isfinite(cfg.lr) and 0 <= cfg.lr_final <= cfg.lr,
            "--lr must be positive and --lr-final in [0, lr]",
        ),
        (len(cfg.hidden) >= 1 and min(cfg.hidden) >= 1, "--hidden needs widths >= 1"),
        (cfg.train_speed > 0 and cfg.n_val >= 1, "--train-speed must be > 0 and --n-val >= 1"),
        (cfg.sb3_steps >= 1 and cfg.planner_episodes >= 1, "--sb3-steps and --planner-episodes must be >= 1"),
        (
            cfg.planner_population > 1 and 1 <= cfg.planner_iterations,
            "planner population > 1, iterations >= 1",
        ),
        (len(cfg.dp_grid) == 3 and min(cfg.dp_grid) >= 3, "--dp-grid needs three sizes >= 3"),
        (cfg.terminal_value in ("none", "dp", "rollout", "learned", "energy"),
         "--terminal-value must be none, dp, rollout, learned or energy"),
        ((cfg.terminal_value in ("rollout", "learned")) == (cfg.terminal_policy is not None),
         "--terminal-value rollout|learned needs --terminal-policy CK (and --terminal-policy one of them)"),
        (cfg.terminal_value not in ("rollout", "learned") or cfg.terminal_steps_to_go % cfg.apply == 0,
         "--terminal-steps-to-go must be a multiple of --apply with --terminal-value rollout|learned"),
        (cfg.terminal_weight > 0 and math.isfinite(cfg.terminal_weight), "--terminal-weight must be > 0"),
        (math.isfinite(cfg.energy_target), "--energy-target must be a finite energy (0: the top at rest)"),
        (cfg.energy_target == 0.0 or cfg.terminal_value == "energy",
         "--energy-target applies only with --terminal-value energy"),
        (cfg.init_from is None or cfg.init_from.is_file(),
         f"--init-from {cfg.init_from}: no such file (an earlier pendulum run's checkpoints/cnt.pt)"),
        (cfg.terminal_policy is None or cfg.terminal_policy.is_file(),
         f"--terminal-policy {cfg.terminal_policy}: no such file (a policy.pt of an earlier pendulum run)"),
        (cfg.rank_on in ("torques", "raw"), "--rank-on must be torques or raw"),
        (cfg.rollout_candidates >= 1 and math.isfinite(cfg.rollout_sigma) and cfg.rollout_sigma >= 0,
         "--rollout-candidates must be >= 1 and --rollout-sigma a finite std >= 0 (N m)"),
        *explore_checks(cfg.explore_sigma, cfg.explore_samples),
        (cfg.select_by in ("episodes", "critic"), "--select-by must be episodes or critic"),
        (cfg.n_val_episodes >= 1, "--n-val-episodes must be >= 1"),
        (cfg.schedule_steps is None or cfg.schedule_steps >= 1, "--schedule-steps must be >= 1"),
        (cfg.lr_horizon in ("chunk", "run"), "--lr-horizon must be chunk or run"),
        (0 <= cfg.terminal_steps_to_go <= 200, "--terminal-steps-to-go must be in [0, 200]"),
        (cfg.train_states in ("uniform", "visited", "reset"), "--train-states: uniform, visited or reset"),
        (0.0 < cfg.mix_fraction < 1.0, "--mix-fraction must be in (0, 1)"),
        (cfg.train_states != "visited" or cfg.select_by == "episodes",
         "--train-states visited needs --select-by episodes (the chunked loop collects the states)"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ValueError(msg)


def _sampler(cfg: PendulumConfig, visited: torch.Tensor | None = None
             ) -> Callable[[int, torch.Generator], torch.Tensor]:
    """Training states ``[B, 3]``: the uniform box, with a share ``mix_fraction`` of
    each batch from reset-like states (train_states=reset) or, given ``visited: [M, 3]``,
    drawn with replacement from those (train_states=visited; the first chunk has none)."""
    def uniform(b: int, gen: torch.Generator) -> torch.Tensor:
        return task.sample_states(b, gen, max_speed=cfg.train_speed)

    if cfg.train_states == "reset":
        def extra(k: int, gen: torch.Generator) -> torch.Tensor:
            return task.reset_states(k, gen)
    elif cfg.train_states == "visited" and visited is not None:
        seen = visited

        def extra(k: int, gen: torch.Generator) -> torch.Tensor:
            return seen[torch.randint(len(seen), (k,), generator=gen)]
    else:
        return uniform

    def mixed(b: int, gen: torch.Generator) -> torch.Tensor:
        k = round(b * cfg.mix_fraction)
        return torch.cat([extra(k, gen), uniform(b - k, gen)])
    return mixed


def _train(cfg: PendulumConfig, out: Path, dp: DPController | None) -> dict[str, Any]:
    """Train CNT and the oracle (as configured); returns networks, histories, wall times.

    Both maximise the same score: the H-step return (plus ``terminal_weight`` x the terminal
    value of ``terminal_value``, if any); CNT only ranks it, the oracle backpropagates through it."""
    terminal = None
    if dp is not None and cfg.terminal_value == "dp":
        terminal = dp.terminal(cfg.terminal_steps_to_go)
    if cfg.terminal_value in ("rollout", "learned") and cfg.terminal_policy is not None:
        base = load(cfg.terminal_policy)
        if cfg.terminal_value == "rollout":
            terminal = task.rollout_value(base, cfg.terminal_steps_to_go, cfg.apply)
        else:
            terminal, got_fit = task.fit_value(base, cfg.terminal_steps_to_go, cfg.apply, seed=cfg.seed)
            write_json(out / "terminal_value_fit.json", got_fit)
    if cfg.terminal_value == "energy":
        terminal = task.energy_deficit_value(target=cfg.energy_target)
    if terminal is not None and cfg.terminal_weight != 1.0:
        value, weight = terminal, cfg.terminal_weight
        terminal = lambda th, thdot: weight * value(th, thdot)  # noqa: E731
    critic = task.make_critic(terminal=terminal)  # x: [B, 3], y: [..., B, H] -> [..., B]
    x_val = task.sample_states(
        cfg.n_val, torch.Generator().manual_seed(1_000_003 + cfg.seed), max_speed=cfg.train_speed
    )
    model = lambda: task.make_policy(cfg.hidden, cfg.horizon, cfg.rank_on == "torques")  # noqa: E731
    if cfg.rank_on == "raw":  # the critic bounds the raw outputs itself (ablation)
        squash, score = task.bound_torques(), critic
        critic = lambda x, y: score(x, squash(y))  # noqa: E731
    got: dict[str, Any] = {"curves": {}, "wall_s": {}}
    if "cnt" in cfg.methods:
        # one CNT run per training seed (restarts = 1: the paper's single run); each restart
        # is validated on the same states (those of cfg.seed), and the best chosen network wins
        runs: list[tuple[float, Any, dict[str, Any]]] = []
        for r in range(cfg.restarts):
            seed = cfg.seed + r
            trainer = CollaborativeTrainer(
                model,
                critic,
                n_networks=cfg.n_networks,
                selection=cfg.selection,
                quiet=cfg.quiet,
                log_dir=out / "tb" / ("cnt" if r == 0 else f"cnt-seed{seed}"),
                lr=cfg.lr,
                batch_size=cfg.batch_size,
                seed=seed,
                lr_schedule=cfg.lr_schedule,
                lr_final=cfg.lr_final,
                schedule_steps=cnt_schedule_steps(cfg),
                explore_sigma=cfg.explore_sigma,
                explore_samples=cfg.explore_samples,
            )
            if cfg.init_from is not None:
                trainer.init_from(cfg.init_from)
            ck = out / "checkpoints" / ("cnt.pt" if r == 0 else f"cnt-seed{seed}.pt")
            mine: dict[str, Any] = {}
            res = _fit_cnt(cfg, trainer, x_val, ck, mine)
            if res.stop_reason == "interrupted":
                raise KeyboardInterrupt(f"checkpoint saved to {ck}")
            best = max(mine["selection"]["kept_sim_return"]) if "selection" in mine else max(res.best_val)
            runs.append((best, res, {**mine, "seed": seed}))
        pick = max(range(len(runs)), key=lambda r: runs[r][0])
        res = runs[pick][1]
        if "selection" in runs[pick][2]:
            got["selection"] = runs[pick][2]["selection"]
        if cfg.restarts > 1:
            got["restarts"] = {"seeds": [m["seed"] for _, _, m in runs], "best_val": [b for b, _, _ in runs],
                               "picked_seed": runs[pick][2]["seed"],
                               "wall_s": [float(r.wall_s) for _, r, _ in runs]}
            res.wall_s = sum(float(r.wall_s) for _, r, _ in runs)  # training time of all restarts
        if cfg.rank_on == "raw":  # deploy raw networks with the same bound the critic applied
            res.networks = [torch.nn.Sequential(net, task.bound_torques()) for net in res.networks]
        got["cnt"], got["wall_s"]["cnt"] = res, res.wall_s
        # the networks as deployed and scored (cnt.pt is the resumable training state)
        atomic_save({"format": FORMAT, "version": VERSION, "inference": res.networks[res.chosen],
                     "networks": res.networks, "chosen": res.chosen, "config": dataclasses.asdict(cfg)},
                    out / "checkpoints" / "policy.pt")
        for i in range(cfg.n_networks):
            got["curves"][f"theta{i + 1}"] = (res.history.samples, [r[i] for r in res.history.val_score])
    if "oracle" in cfg.methods:
        orc = train_gradient_oracle(
            model,
            _sampler(cfg),
            critic,
            max_steps=cfg.max_steps,
            val_inputs=x_val,
            eval_every=cfg.eval_every,
            quiet=cfg.quiet,
            log_dir=out / "tb" / "oracle",
            lr=cfg.lr,
            batch_size=cfg.batch_size,
            seed=cfg.seed,
            lr_schedule=cfg.lr_schedule,
            lr_final=cfg.lr_final,
        )
        atomic_save(
            {
                "format": FORMAT,
                "version": VERSION,
                "inference": orc.network,
                "history": orc.history.to_dict(),
                "config": dataclasses.asdict(cfg),
            },
            out / "checkpoints" / "oracle.pt",
        )
        net = orc.network
        got["oracle"] = torch.nn.Sequential(net, task.bound_torques()) if cfg.rank_on == "raw" else net
        got["wall_s"]["oracle"] = orc.wall_s
        got["curves"]["oracle"] = (orc.history.samples, [r[0] for r in orc.history.val_score])
    return got


def cnt_schedule_steps(cfg: PendulumConfig) -> int | None:
    """The trainer's ``schedule_steps``: None makes each ``fit(max_steps=chunk_end)`` call
    its own cosine horizon (lr_horizon=chunk)."""
    return None if cfg.lr_horizon == "chunk" else cfg.schedule_steps or cfg.max_steps


def _fit_cnt(
    cfg: PendulumConfig, trainer: CollaborativeTrainer, x_val: torch.Tensor, path: Path, got: dict[str, Any]
) -> Any:
    """CNT training, checkpointed to ``path``.  ``select_by="critic"``: each network at its best
    mean validation critic (the trainer's rule).  ``select_by="episodes"``: see
    :func:`fit_selecting_by_episodes` (validation states of ``cfg.seed`` whatever the trainer's seed)."""
    if cfg.select_by == "critic":
        return trainer.fit(
            _sampler(cfg),
            max_steps=cfg.max_steps,
            val_inputs=x_val,
            eval_every=cfg.eval_every,
            patience=None,
            checkpoint_path=path,
            checkpoint_every=cfg.eval_every * 5,
        )
    res, got["selection"] = fit_selecting_by_episodes(cfg, trainer, x_val, path)
    return res


def fit_selecting_by_episodes(
    cfg: PendulumConfig,
    trainer: CollaborativeTrainer,
    x_val: torch.Tensor,
    checkpoint_path: Path | None = None,
    after_chunk: Callable[[torch.nn.Module], bool] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Train in chunks of ``eval_every`` steps; after each, every network flies
    ``n_val_episodes`` closed-loop episodes in the batched dynamics from reset-like
    states (a validation seed, not the evaluation seeds).  Each network is kept at its
    best such return and the chosen one has the highest.  ``after_chunk(chosen so far)``
    may stop training early by returning True.  Returns the ``FitResult`` (networks
    replaced by the kept ones) and the selection record."""
    x0 = task.reset_states(cfg.n_val_episodes, torch.Generator().manual_seed(2_000_003 + cfg.seed))
    best: list[tuple[float, torch.nn.Module | None, int]] = [(-math.inf, None, 0)] * cfg.n_networks
    trace: list[list[float]] = []
    stops = list(range(cfg.eval_every, cfg.max_steps, cfg.eval_every)) + [cfg.max_steps]
    done: list[int] = []
    starts = torch.Generator().manual_seed(3_000_003 + cfg.seed)  # visited-state rollouts
    visited: torch.Tensor | None = None  # [M, 3] with train_states=visited
    for stop in stops:
        res = trainer.fit(
            _sampler(cfg, visited),
            max_steps=stop,
            val_inputs=x_val,
            eval_every=cfg.eval_every,
            patience=None,
            checkpoint_path=checkpoint_path,
            checkpoint_every=cfg.eval_every * 5,
        )
        if res.stop_reason == "interrupted":
            return res, {}
        scores, flying = [], []
        for i in range(cfg.n_networks):
            net = trainer.ensemble.network(i)
            flown = torch.nn.Sequential(net, task.bound_torques()) if cfg.rank_on == "raw" else net
            flying.append(flown)
            scores.append(float(task.simulate_episodes(flown, x0, cfg.apply).mean()))
            if scores[-1] > best[i][0]:
                best[i] = (scores[-1], net, trainer.step)
        if cfg.train_states == "visited":
            x_roll = task.reset_states(cfg.n_val_episodes, starts)
            visited = torch.cat([task.visited_states(f, x_roll, cfg.apply)[1].reshape(-1, 3) for f in flying])
        trace.append(scores)
        done.append(stop)
        leader = max(range(cfg.n_networks), key=lambda i: best[i][0])
        if after_chunk is not None and after_chunk(best[leader][1]):  # type: ignore[arg-type]
            break
    res.networks = [net for _, net, _ in best if net is not None]
    res.chosen = max(range(cfg.n_networks), key=lambda i: best[i][0])
    res.network = res.networks[res.chosen]
    return res, {
        "steps": done,
        "sim_returns": trace,
        "kept_step": [b[2] for b in best],
        "kept_sim_return": [b[0] for b in best],
    }


def _controllers(
    cfg: PendulumConfig, trained: dict[str, Any], out: Path, dp: DPController | None
) -> dict[str, tuple[task.Planner, int]]:
    """Every method as ``(planner, apply)``; SB3 models are trained here (zoo settings)."""
    ctl: dict[str, tuple[task.Planner, int]] = {}
    if "cnt" in trained:
        for i, net in enumerate(trained["cnt"].networks):
            ctl[f"theta{i + 1}"] = (task.network_planner(net), cfg.apply)
            if cfg.replan_every_step and cfg.apply > 1:
                ctl[f"theta{i + 1}_replan1"] = (task.network_planner(net), 1)
            if cfg.test_rollout:
                rollout = RolloutPlanner(task.network_planner(net), cfg.apply, cfg.rollout_candidates,
                                         cfg.rollout_sigma, cfg.apply, seed=cfg.seed)
                ctl[f"theta{i + 1}_rollout"] = (rollout, cfg.apply)
    if "oracle" in trained:
        ctl["oracle"] = (task.network_planner(trained["oracle"]), cfg.apply)
    for algo in ("ddpg", "td3", "sac"):
        if algo in cfg.methods:
            ctl[algo], trained["wall_s"][algo] = _sb3(cfg, algo, out)
    if "planner" in cfg.methods:
        elites = max(2, cfg.planner_population // 10)
        cem = (cfg.horizon, cfg.planner_population, elites, cfg.planner_iterations, cfg.seed)
        ctl[f"planner{cfg.horizon}"] = (CEMPlanner(*cem), cfg.apply)
        if cfg.planner_warm:
            ctl[f"planner{cfg.horizon}_warm"] = (CEMPlanner(*cem, warm_start=True), cfg.apply)
    if "dp" in cfg.methods and dp is not None:
        ctl["dp"] = (dp, 1)
    return ctl


def _sb3(cfg: PendulumConfig, algo: str, out: Path) -> tuple[tuple[task.Planner, int], float]:
    """Train (zoo settings) or, with ``--sb3-dir`` holding ``<algo>.zip``, reuse an SB3 model."""
    from ..baselines.sb3 import load_sb3, sb3_planner, train_sb3

    folder = cfg.sb3_dir or out / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    path, meta = folder / f"{algo}.zip", folder / f"{algo}.json"
    if cfg.sb3_dir is not None and path.is_file() and meta.is_file():
        info = json.loads(meta.read_text())
        if info.get("seed") != cfg.seed or info.get("steps") != cfg.sb3_steps:
            raise ValueError(
                f"{path} was trained with {info}; this run asks for seed {cfg.seed}, "
                f"{cfg.sb3_steps} steps -- use another --sb3-dir"
            )
        return (sb3_planner(load_sb3(path)), 1), float(info["wall_s"])
    model, wall = train_sb3(algo, seed=cfg.seed, steps=cfg.sb3_steps, save=path)  # type: ignore[arg-type]
    info = {"algo": algo, "seed": cfg.seed, "steps": cfg.sb3_steps, "wall_s": wall}
    atomic_write_text(meta, json.dumps(info))
    return (sb3_planner(model), 1), wall


LABELS = {
    "theta1": "theta_1 (CNT, 25 planned / 5 applied)",
    "theta2": "theta_2 (CNT)",
    "theta3": "theta_3 (CNT)",
    "ddpg": "DDPG (SB3, zoo)",
    "td3": "TD3 (SB3, zoo)",
    "sac": "SAC (SB3, zoo)",
    "oracle": "gradient oracle (same net, backprop through dynamics)",
    "planner25": "planner25 (true-model CEM, 25/5: the design's ceiling)",
    "planner50": "planner50 (true-model CEM, 50 planned)",
    "planner25_warm": "planner25, warm-started from its last plan (beyond paper: a stronger ceiling)",
    "dp": "DP optimum (grid)",
    **{f"theta{i}_replan1": f"theta_{i}, re-planned every step (beyond paper)" for i in (1, 2, 3)},
    **{f"theta{i}_rollout": f"theta_{i} inside the rollout algorithm (beyond paper; true model at test time)"
       for i in (1, 2, 3)},
}


def _table(
    title: str,
    rows: dict[str, dict[str, Any]],
    paper: dict[str, dict[str, float]],
    notes: list[str],
    chosen: str | None,
) -> str:
    lines = [
        f"## {title}",
        "",
        "| method | episodes | mean | std | geomean | best 100-ep window | "
        "paper mean | paper std | paper geomean |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def f(x: float | None) -> str:
        return "—" if x is None else f"{x:.2f}"

    for key, r in rows.items():
        p = paper.get(key, {})
        mark = " **(chosen)**" if key == chosen else ""
        lines.append(
            f"| {LABELS.get(key, key)}{mark} | {r['episodes']} | {f(r['mean'])} | {f(r['std'])} | "
            f"{f(r['geomean'])} | {f(r.get('best_window_mean'))} | {f(p.get('mean'))} | "
            f"{f(p.get('std'))} | {f(p.get('geomean'))} |"
        )
    return "\n".join(lines + [""] + [f"- {n}" for n in notes]) + "\n"


def run(cfg: PendulumConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    validate(cfg)
    created = prepare_out(cfg.out, cfg.overwrite, resume=False)
    write_json(cfg.out / "config.json", cfg)
    (cfg.out / "checkpoints").mkdir(exist_ok=True)
    t0 = time.perf_counter()
    try:
        t_dp = time.perf_counter()
        dp = DPController(*cfg.dp_grid) if "dp" in cfg.methods or cfg.terminal_value == "dp" else None
        t_dp = time.perf_counter() - t_dp
        trained = _train(cfg, cfg.out, dp)
        if dp is not None:
            trained["wall_s"]["dp"] = t_dp
        ctl = _controllers(cfg, trained, cfg.out, dp)
        n_max = max(cfg.episodes)
        returns: dict[str, np.ndarray] = {}
        for name, (planner, apply) in ctl.items():
            n = min(n_max, cfg.planner_episodes) if name.startswith("planner") else n_max
            returns[name] = task.run_episodes(planner, range(cfg.eval_seed, cfg.eval_seed + n), apply=apply)[
                0
            ]
    except Exception:
        if created:
            shutil.rmtree(cfg.out, ignore_errors=True)
        raise
    rows = {k: task.summarize(r) for k, r in returns.items()}
    rows_100 = {k: task.summarize(r[:100]) for k, r in returns.items()}
    chosen = f"theta{trained['cnt'].chosen + 1}" if "cnt" in trained else None
    # each CNT row against the true-model planner on the same (first <= 100) episodes
    ceiling = returns.get(f"planner{cfg.horizon}")
    n_gap = min(100, len(ceiling)) if ceiling is not None else 0
    gaps = {
        k: float(r[:n_gap].mean() / ceiling[:n_gap].mean() - 1)  # type: ignore[index]
        for k, r in returns.items()
        if n_gap and k.startswith("theta")
    }
    wall = time.perf_counter() - t0
    results: dict[str, Any] = {
        "experiment": "pendulum",
        "budget": cfg.budget,
        "metric": "episode return in gymnasium Pendulum-v1",
        "unit": "return (200 steps)",
        "rows": rows,
        "rows_100": rows_100,
        "chosen": chosen,
        "paper": {"table4_best100": PAPER_100, "table5_10000": PAPER_10K},
        "gap_to_planner_100": gaps,
        "train_wall_s": trained["wall_s"],
        "wall_s": wall,
        "config": cfg,
        "cntrain_version": __version__, "machine": machine(),
        "eval_seeds": [cfg.eval_seed, cfg.eval_seed + n_max - 1],
        "curves": trained["curves"],
        "selection": trained.get("selection"),
        "restarts": trained.get("restarts"),
    }
    notes = [
        f"budget `{cfg.budget}`"
        + (f", recipe `{cfg.recipe}` (beyond the paper)" if cfg.recipe != "paper" else "")
        + f"; episodes start at `reset(seed={cfg.eval_seed} + e)`; chosen network "
        f"(select_by={cfg.select_by}, selection={cfg.selection}): {chosen}; training wall s: "
        + ", ".join(f"{k} {v:.0f}" for k, v in trained["wall_s"].items()),
        "geomean = -exp(mean(log(-return))); the paper's Table 4 is its *best* 100-episode window, "
        "shown beside our first 100 episodes; our best window over the long run is its own column.",
        "paper rows: Pendulum-v0 (velocity clipped after the angle update); ours: Pendulum-v1.",
    ]
    if trained.get("restarts"):
        rs = trained["restarts"]
        notes.append(f"CNT: best of {len(rs['seeds'])} training seeds {rs['seeds']} by validation return "
                     f"({', '.join(f'{v:.1f}' for v in rs['best_val'])}): seed {rs['picked_seed']}; its "
                     "networks are theta1..; the CNT training time is the sum over the runs.")
    if gaps:
        notes.append(
            f"mean over the first {n_gap} episodes relative to planner{cfg.horizon} on the same episodes: "
            + ", ".join(f"{k} {v:+.1%}" for k, v in gaps.items())
        )
    first = _table("First 100 episodes (paper Table 4)", rows_100, PAPER_100, notes, chosen)
    text = f"# Inverted pendulum (paper Section 4.3)\n\n{first}"
    if n_max > 100:
        text += "\n" + _table(f"{n_max} episodes (paper Table 5)", rows, PAPER_10K, [], chosen)
    _plots(cfg, trained, returns, chosen)
    atomic_write_text(cfg.out / "table.md", text)
    write_json(cfg.out / "results.json", results)
    return results


def _plots(
    cfg: PendulumConfig, trained: dict[str, Any], returns: dict[str, np.ndarray], chosen: str | None
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if trained["curves"]:
        plot_curves(
            cfg.out / "curves.png",
            trained["curves"],
            "samples seen",
            "mean 25-step critic (validation)",
            "Pendulum: training curves",
        )
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    lo = min(float(r.min()) for r in returns.values())
    bins = [float(b) for b in np.linspace(lo, 0, 60)]
    for name, r in returns.items():
        if not name.endswith("_replan1"):
            ax.hist(r, bins=bins, histtype="step", lw=1.3, label=f"{name} ({len(r)})", density=True)
    ax.set_xlabel("episode return")
    ax.set_ylabel("density")
    ax.set_title("Pendulum-v1: distribution of episode returns")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(cfg.out / "returns_hist.png")
    plt.close(fig)
    if chosen is not None:
        net = trained["cnt"].networks[int(chosen[-1]) - 1]
        rets, th = task.run_episodes(
            task.network_planner(net),
            range(cfg.eval_seed, cfg.eval_seed + 4),
            apply=cfg.apply,
            record_theta=True,
        )
        assert th is not None
        fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
        t = np.arange(th.shape[1]) * task.PendulumDynamics().dt
        for e in range(th.shape[0]):
            ax.plot(
                t,
                np.asarray(task.angle_normalize(torch.as_tensor(th[e]))),
                label=f"seed {cfg.eval_seed + e}: return {rets[e]:.1f}",
            )
        ax.set_xlabel("time (s)")
        ax.set_ylabel("theta (rad, 0 = upright)")
        ax.set_title(f"{chosen}: theta(t), 25 planned / {cfg.apply} applied")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(cfg.out / "theta_t.png")
        plt.close(fig)
