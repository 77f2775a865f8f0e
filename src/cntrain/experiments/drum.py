"""Drum experiment: paper Section 4.4, Table 6 (cosine similarity, simulation / real world).

CNT's theta_1..3 (trained from the drum critic alone) and the hand-designed stroke
controller play (a) held-out playable random rhythms and metric patterns on the nominal
plant ("sim") and (b) the 3-minute human-like performance on the mismatched plant with
audio rendering and librosa onset detection ("real", our stand-in for the robot).  Scores:
the paper's strict 10 ms cosine; ``sim_ms_error`` = mean |timing error| of matched onsets.
Supervised phi is impossible here: there are no labels (commands) to learn from.

    cntrain reproduce drum --budget quick|paper [--recipe recommended] --out DIR
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from .. import __version__
from ..baselines.stroke import StrokeController
from ..core.checkpoint import atomic_write_text
from ..core.trainer import CollaborativeTrainer
from ..tasks import drum
from ..tasks import drum_material as material
from ..tasks import drum_real as real
from ..tasks.drum_plant import DrumConfig
from .common import (
    Recipe,
    Recipes,
    RunOptions,
    derive_seed,
    fit_resumable,
    machine,
    output_folder,
    plot_curves,
    preset,
    recipe_check,
    require,
    seed_check,
    training_checks,
    write_json,
)
from .drum_report import plot_performance, table

__all__ = ["DrumExperimentConfig", "BUDGETS", "RECIPES", "DRUM", "REPLAY_RHYTHMS", "config_for",
           "make_trainer", "strict_val_score", "validation_rhythms", "replay_windows", "run"]

DRUM = DrumConfig()
"""Plant, input and score constants of the task (our choices; see :mod:`cntrain.tasks.drum_plant`)."""
REPLAY_RHYTHMS = 64
"""Training rhythms the networks play in each replay round."""
PLOT_FROM_S = 20.0
"""Start of the 2 s of the performance shown in performance.png."""


@dataclass
class DrumExperimentConfig(RunOptions):
    """Drum experiment (paper Section 4.4, Table 6); defaults: the paper's design and budget.

    ``--budget quick`` swaps in the short preset (``BUDGETS``) and ``--recipe recommended``
    the README's beyond-paper recipe (``RECIPES``) before other flags apply; ``--seed``
    seeds initialisation, batches, training and validation rhythms."""

    recipe: Recipe = "paper"
    """paper: the paper's design (with our dense critic; every beyond-paper option off);
    recommended: the README's beyond-paper recipe for this budget (``RECIPES``), set before other flags."""
    out: Path = Path("runs/drum")
    """Output folder for results.json, table.md, performance.png, curves.png, config.json."""
    hidden: tuple[int, ...] = (48, 48)
    """Channels of the time-convolutional policy's layers (cntrain.tasks.drum_policy)."""
    headroom: float = 1.0
    """Policy outputs are headroom * command_scale * tanh(h); the plant clips commands to its
    limit (1: outputs bounded at the limit, the paper's design; > 1 beyond the paper)."""
    rebound_penalty: float = 0.0
    """Beyond the paper: critic score lost per onset within 20 ms after another (a sounding rebound)."""
    height_penalty: float = 0.0
    """Beyond the paper: critic score lost per radian of the stick's mean height above 0.2 rad
    over a window (a preference for short strokes)."""
    aim_ms: float = 0.0
    """Beyond the paper: the critic's target bumps sit this many ms from each bin's centre
    (negative: earlier in the bin, leaving room for a plant that strikes late; 0: the centre)."""
    corners: bool = False
    """Beyond the paper: the critic scores every window as the mean over the nominal plant and
    the slow and fast corners of a +-20 % mismatch box (cntrain.tasks.drum_critic.PlantCorners)."""
    explore_sigma: float = 0.0
    """Beyond the paper: the critic scores every command plus Gaussian noise of this std (rad/s)
    and Eq. 2-3 pull toward those scored commands (0: off, the paper)."""
    n_networks: int = 3
    """Networks trained together (paper: 3)."""
    batch_size: int = 256
    """Windows per step."""
    lr: float = 3e-3
    """Adam learning rate, shared by all networks."""
    lr_final: float = 1.5e-4
    """End of the cosine learning-rate decay."""
    max_steps: int = 15_000
    """Step cap."""
    eval_every: int = 500
    """Steps between validations."""
    patience: int | None = None
    """Stop after this many validations without improvement (None: never)."""
    n_train_rhythms: int = 512
    """Playable random rhythms (10 s each) cut into training windows."""
    replay_rounds: int = 5
    """Training runs in replay_rounds + 1 equal stages; after each but the last, the networks
    play 64 new training rhythms and the windows they met (their own stick states, the
    rhythm's targets) join the training windows (0: generated states only)."""
    n_val: int = 16
    """Validation rhythms of each kind (playable random rhythms and metric patterns, own seeds):
    every eval_every steps each network plays them closed loop, and its parameters with the
    best strict 10 ms cosine are the ones kept."""
    selection: Literal["random", "best", "ensemble"] = "random"
    """Network deployed: random (the paper: one of the N, seeded), best (the highest kept
    validation score) or ensemble (the output average of all N, an extra row); beyond the paper."""
    n_test: int = 16
    """Held-out rhythms of each kind (playable random rhythms and metric patterns; fixed seeds)."""
    test_duration_ms: int = 10_000
    """Length of each held-out rhythm."""
    rhythm_file: Path | None = None
    """Real-world performance from a rhythm file (one onset in ms per line) instead of the
    generated human-like one."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {"batch_size": 128, "max_steps": 5000, "eval_every": 250, "replay_rounds": 9},
}

# Beyond the paper (README, docs/drum.md): short strokes from a critic aimed early in the bin,
# scored on the nominal and two corner plants, with exploration noise, and the best-validated
# network deployed instead of a random one.
_RECOMMENDED: dict[str, Any] = {"headroom": 1.5, "rebound_penalty": 0.5, "height_penalty": 0.5,
                                "corners": True, "explore_sigma": 2.0, "aim_ms": -1.5, "selection": "best"}
RECIPES: Recipes = {
    "paper": {"paper": {}, "quick": {}},
    "recommended": {
        "paper": {**_RECOMMENDED, "batch_size": 128, "eval_every": 250, "max_steps": 10_000,
                  "replay_rounds": 19},
        "quick": {**_RECOMMENDED, "aim_ms": -1.0, "n_val": 32, "max_steps": 2500, "replay_rounds": 4},
    },
}


def config_for(budget: str, recipe: str = "paper", **overrides: Any) -> DrumExperimentConfig:
    """The preset of ``budget``, then ``recipe``'s settings for that budget, then ``overrides``."""
    cfg: DrumExperimentConfig = preset(DrumExperimentConfig, BUDGETS, budget, RECIPES, recipe, **overrides)
    return cfg


def validate(cfg: DrumExperimentConfig) -> None:
    require(cfg.budget, BUDGETS, [
        *training_checks(cfg),
        seed_check(cfg.seed),
        recipe_check(cfg.recipe, RECIPES),
        (min(cfg.n_train_rhythms, cfg.n_val, cfg.n_test) >= 1,
         "--n-train-rhythms, --n-val and --n-test need at least one rhythm"),
        (cfg.headroom >= 1.0, "--headroom must be >= 1 (the outputs must reach the plant's limit)"),
        (cfg.rebound_penalty >= 0 and cfg.height_penalty >= 0,
         "--rebound-penalty and --height-penalty must be >= 0"),
        (abs(cfg.aim_ms) < DRUM.bin_ms / 2,
         f"--aim-ms must lie inside the bin: |aim-ms| < {DRUM.bin_ms / 2:g}"),
        (cfg.explore_sigma >= 0, "--explore-sigma must be >= 0 (0: off)"),
        (cfg.selection in ("random", "best", "ensemble"), "--selection must be random|best|ensemble"),
        (cfg.replay_rounds >= 0, "--replay-rounds must be >= 0"),
        (cfg.test_duration_ms >= 1000 and cfg.test_duration_ms % DRUM.window_ms == 0,
         "--test-duration-ms must be >= 1000 and a multiple of the 200 ms window"),
    ])
    if cfg.rhythm_file is not None:
        rhythm = material.read_rhythm_file(cfg.rhythm_file, DRUM)  # bad files fail before any work
        if not len(rhythm.onsets_ms):
            raise ValueError(f"--rhythm-file {str(cfg.rhythm_file)!r} holds no onset times (only blank or "
                             "comment lines): nothing to play; write one onset time in ms per line")


def strict_val_score(rhythms: list[material.Rhythm]) -> Callable[[list[nn.Module]], list[float]]:
    """The trainer's ``val_score``: the strict 10 ms cosine of each network playing ``rhythms``
    closed loop on the nominal plant (the test's protocol on validation rhythms), instead of
    the mean critic score on fixed windows.  Training itself (batches, critic, Eq. 1-3) is
    unchanged; this decides which parameters are kept as each network's best, and the dense
    critic's optimum is not the metric's."""
    @torch.no_grad()
    def score(networks: list[nn.Module]) -> list[float]:
        return [float(np.mean(c)) for c in drum.sim_cosines(networks, rhythms, DRUM)[0]]
    return score


def validation_rhythms(n: int, seed: int) -> list[material.Rhythm]:
    """The strict validation set of training seed ``seed``: ``n`` playable random rhythms and ``n``
    metric patterns (:func:`strict_val_score` plays them)."""
    return (material.random_rhythms(n, DRUM, seed=derive_seed(seed, "drum_val"))[0]
            + material.metric_patterns(n, DRUM, derive_seed(seed, "drum_val", 1)))


def make_trainer(cfg: DrumExperimentConfig, windows: torch.Tensor) -> CollaborativeTrainer:
    """The CNT trainer of a run on the training ``windows`` (networks, critic, schedule and
    validation from ``cfg``), before any training: :func:`run` trains it; a finished run's
    checkpoint restores into it."""
    task = drum.task(DRUM, windows=windows, hidden=cfg.hidden, headroom=cfg.headroom, aim_ms=cfg.aim_ms,
                     rebound_penalty=cfg.rebound_penalty, height_penalty=cfg.height_penalty,
                     corners=cfg.corners, n_test=cfg.n_test, test_duration_ms=cfg.test_duration_ms)
    rhythms = validation_rhythms(cfg.n_val, cfg.seed)
    return task.trainer(n_networks=cfg.n_networks, lr=cfg.lr, batch_size=cfg.batch_size, seed=cfg.seed,
                        backend="loop", lr_schedule="cosine", lr_final=cfg.lr_final,
                        schedule_steps=cfg.max_steps, quiet=cfg.quiet, selection=cfg.selection,
                        log_dir=cfg.out / "tb", val_score=strict_val_score(rhythms),
                        explore_sigma=cfg.explore_sigma, task={"kind": "drum"})


def replay_windows(trainer: CollaborativeTrainer, seed: int, stage: int) -> torch.Tensor:
    """The windows the current networks meet on ``REPLAY_RHYTHMS`` new training rhythms:
    ``[N * rhythms * windows, 32]`` (their own states at each window start)."""
    rhythms = material.random_rhythms(REPLAY_RHYTHMS, DRUM, seed=derive_seed(seed, "drum_replay", stage))[0]
    nets = trainer.ensemble.networks()
    grid = material.to_grid(rhythms, rhythms[0].duration_ms).repeat(len(nets), 1)
    return drum.play(drum.PerRow(nets), grid, DRUM).inputs.flatten(0, 1)


def run(cfg: DrumExperimentConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    validate(cfg)
    with output_folder(cfg) as t0:  # a failed run leaves nothing behind
        return _run(cfg, t0)


def _run(cfg: DrumExperimentConfig, t0: float) -> dict[str, Any]:
    pool = material.training_windows(cfg.n_train_rhythms, DRUM, seed=derive_seed(cfg.seed, "drum_train"))
    trainer = make_trainer(cfg, pool)
    ck = cfg.out / "checkpoints" / "cnt.pt"
    stages = cfg.replay_rounds + 1
    for stage in range(stages):  # training in stages, the networks' own windows joining between them
        last = stage == stages - 1
        steps = cfg.max_steps if last else cfg.max_steps * (stage + 1) // stages
        result = fit_resumable(trainer, pool, ck, cfg.resume, cfg.eval_every * 4, max_steps=max(1, steps),
                               val_inputs=pool[:1],  # val_score scores
                               eval_every=cfg.eval_every, patience=cfg.patience)
        if last or result.stop_reason == "patience":
            break
        pool = torch.cat([pool, replay_windows(trainer, cfg.seed, stage)])
    t_train = time.perf_counter() - t0

    sim_set = drum.held_out_rhythms(cfg.n_test, cfg.n_test, cfg.test_duration_ms, DRUM)
    if cfg.rhythm_file is not None:
        performance, source = material.read_rhythm_file(cfg.rhythm_file, DRUM), str(cfg.rhythm_file)
    else:
        performance, source = real.human_performance(DRUM), "generated (cntrain.tasks.drum_real.HumanModel)"
    latency = real.detection_latency_ms()
    policies: list[nn.Module] = [n.eval() for n in result.networks]
    names = [f"theta{i + 1}" for i in range(len(policies))]
    chosen = result.chosen
    if cfg.selection == "ensemble":  # the deployed network is the output average of all N
        policies.append(result.network)
        names.append("ensemble")
        chosen = len(names) - 1
    cnt_rows, cnt_play = drum.evaluate_policies(policies, sim_set, cfg.n_test, performance, DRUM, latency)
    script_rows, script_play = drum.evaluate_policies([StrokeController(DRUM)], sim_set, cfg.n_test,
                                                      performance, DRUM, latency)
    rows: dict[str, Any] = dict(zip(names, cnt_rows, strict=True))
    rows["scripted"] = script_rows[0]
    rows["phi"] = {"sim": None, "real": None, "sim_ms_error": None,
                   "note": "impossible: no labels (no target commands exist to learn from)"}
    wall = time.perf_counter() - t0
    h = result.history
    curves = {f"theta{i + 1}": (h.samples, [v[i] for v in h.val_score]) for i in range(cfg.n_networks)}
    results: dict[str, Any] = {
        "experiment": "drum", "budget": cfg.budget, "metric": "strict 10 ms cosine similarity",
        "unit": "cosine", "rows": rows, "paper": drum.PAPER, "wall_s": wall, "train_wall_s": t_train,
        "config": cfg, "task": DRUM, "cntrain_version": __version__, "machine": machine(),
        "chosen": names[chosen],
        "steps": result.steps, "samples_seen": result.samples_seen, "stop_reason": result.stop_reason,
        "performance": {"source": source, "onsets": int(len(performance.onsets_ms)),
                        "duration_s": performance.duration_ms / 1000.0},
        "real_world": dataclasses.asdict(real.RealWorld()), "detector_latency_ms": latency,
        "sim_set": {"random": cfg.n_test, "metric": cfg.n_test, "seed": drum.HELD_OUT_SEED},
        "curves": curves,
    }
    plot_curves(cfg.out / "curves.png", curves, "samples seen", "validation strict cosine (closed loop)",
                "Drum: CNT training")
    plot_performance(cfg.out / "performance.png", performance, cnt_play, chosen,
                     names[chosen].replace("theta", "theta_"), script_play,
                     PLOT_FROM_S, DRUM)
    atomic_write_text(cfg.out / "table.md", table(results))
    write_json(cfg.out / "results.json", results)
    return results
