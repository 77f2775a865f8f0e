"""Drum experiment: paper Section 4.4, Table 6 (cosine similarity, simulation / real world).

CNT's theta_1..3 (trained from the drum critic alone) and the hand-designed stroke
controller play (a) held-out playable random rhythms and metric patterns on the nominal
plant ("sim") and (b) the 3-minute human-like performance on the mismatched plant with
audio rendering and librosa onset detection ("real", our stand-in for the robot).  Scores:
the paper's strict 10 ms cosine; ``sim_ms_error`` = mean |timing error| of matched onsets.
Supervised phi is impossible here: there are no labels (commands) to learn from.

    cntrain reproduce drum --budget quick|paper --out DIR
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import torch
from torch import nn

from .. import __version__
from ..baselines.stroke import StrokeController
from ..core.checkpoint import atomic_save, atomic_write_text
from ..core.trainer import CollaborativeTrainer
from ..tasks import drum as task
from ..tasks import drum_material as material
from ..tasks import drum_real as real
from ..tasks.drum import CriticKind, Precision
from ..tasks.drum_plant import DrumConfig, PlantParams
from .common import (
    Recipe,
    Recipes,
    RunOptions,
    explore_checks,
    machine,
    output_folder,
    plot_curves,
    preset,
    recipe_check,
    require,
    training_checks,
    write_json,
)
from .drum_report import PAPER, plot_performance, table

__all__ = ["DrumExperimentConfig", "PAPER", "RECIPES", "ValidationHistory", "combine_plant_scores",
           "config_for", "held_out_rhythms", "make_trainer", "policy_network", "run"]

Validation = Literal["strict", "critic", "robust", "worst", "floor"]


@dataclass
class DrumExperimentConfig(RunOptions):
    """Drum experiment (paper Section 4.4, Table 6); defaults: the paper budget.

    ``--budget quick`` (about 3 min on 2 CPU cores) swaps in the short preset (``BUDGETS``)
    and ``--recipe recommended`` the beyond-paper recipe (``RECIPES``) before other flags
    apply; ``--seed`` seeds initialisation, batches and training rhythms."""

    recipe: Recipe = "paper"
    """paper: the paper's design (with our dense critic; every beyond-paper option off);
    recommended: the README's beyond-paper recipe for this budget (``RECIPES``), set before other flags."""
    out: Path = Path("runs/drum")
    """Output folder for results.json, table.md, performance.png, curves.png, config.json."""
    task: DrumConfig = field(default_factory=DrumConfig)
    """Plant, input and score constants (our choices; see cntrain.tasks.drum_plant)."""
    network: Literal["conv", "mlp"] = "conv"
    """conv: time-convolutional policy (weights shared over time); mlp: 32 -> hidden -> 40."""
    hidden: tuple[int, ...] = (48, 48)
    """Channels (conv) or hidden widths (mlp)."""
    kernel: int = 9
    """Width (bins, odd) of the conv policy's kernels."""
    precision: Precision = "float32"
    """Arithmetic of the conv policy's convolutions: float32 | bfloat16 (faster where the CPU
    has bfloat16 matrix units; weights and optimiser stay float32)."""
    headroom: float = 1.0
    """Policy outputs are headroom * command_scale * tanh(h); the plant clips commands to its
    limit (1: outputs bounded at the limit, the spec's design; > 1 beyond the paper)."""
    critic: CriticKind = "dense"
    """Training critic: plain | wide | soft | dense (see cntrain.tasks.drum.make_critic)."""
    plant_spread: float = 0.0
    """Domain randomisation (beyond the paper): the critic plays each group of windows on a
    plant whose tau, restitution and command limit are scaled by U[1 - s, 1 + s] (0: nominal)."""
    plant_max_delay_ms: int = 0
    """Domain randomisation: actuation delay drawn from 0..this many ms per group (0: none)."""
    plant_groups: int = 16
    """Randomised plants per critic call (the batch size must be a multiple)."""
    init_from: Path | None = None
    """Start from the kept networks of this earlier run's checkpoint (its checkpoints/cnt.pt),
    e.g. to fine-tune them on another critic; the optimiser and schedule start fresh."""
    plant_nominal_groups: int = 0
    """Domain randomisation: how many of the plant_groups play the nominal plant (0: none)."""
    soft_weight: float = 0.5
    """Weight of the soft strike train in the dense critic."""
    wide_weight: float = 1.0
    """Weight of the wide-kernel onset cosine in the dense critic."""
    count_penalty: float = 0.25
    """Score lost per onset more or fewer than the window's targets (soft, dense)."""
    rebound_penalty: float = 0.0
    """Beyond the paper: score lost per onset within rebound_ms after another (a sounding rebound)."""
    rebound_ms: int = 20
    """Window after an onset in which another onset counts as a rebound (rebound_penalty)."""
    height_penalty: float = 0.0
    """Beyond the paper: score lost per radian of the stick's mean height above height_free over a
    window (a preference for short strokes)."""
    height_free: float = 0.2
    """Height (rad) up to which height_penalty costs nothing."""
    strict_weight: float = 0.0
    """Beyond the paper: weight of the window's strict 10 ms cosine (the evaluation metric on the
    window) added to the critic's score, so an onset just outside its bin ranks below one inside."""
    aim_ms: float = 0.0
    """Beyond the paper: the critic's target bumps sit this many ms from each bin's centre
    (negative: earlier in the bin, leaving room for a plant that strikes late; 0: the centre)."""
    explore_sigma: float = 0.0
    """Beyond the paper: the critic scores every command plus Gaussian noise of this std (rad/s)
    and Eq. 2-3 pull toward those scored commands (0: off, the paper)."""
    explore_samples: int = 1
    """Beyond the paper, with --explore-sigma: noise draws per network and step; the critic scores
    them all and each network's best-scoring draw stands for it in Eq. 1-3 (1: one draw)."""
    corners: bool = False
    """Beyond the paper: the critic scores every window as the mean over the nominal plant and
    the slow and fast corners of a mismatch box (corner_spread, corner_delay_ms)."""
    corner_spread: float = 0.2
    """Corners: relative change of tau, restitution and the command limit (the spec's "up to 20%")."""
    corner_delay_ms: int = 2
    """Corners: actuation delay of the slow corner (ms)."""
    continuation_ms: int = 50
    """The critic also scores this stretch of the next window, played with u = 0."""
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
    max_time_s: float | None = None
    """Wall-clock cap on training (None: none)."""
    eval_every: int = 500
    """Steps between validations."""
    patience: int | None = None
    """Stop after this many validations without improvement (None: never)."""
    n_train_rhythms: int = 512
    """Playable random rhythms (10 s each) cut into training windows."""
    replay_rounds: int = 5
    """Training runs in replay_rounds + 1 equal stages; after each but the last, the networks
    play n_replay_rhythms new training rhythms and the windows they met (their own stick
    states, the rhythm's targets) join the training windows (0: generated states only)."""
    n_replay_rhythms: int = 64
    """Rhythms played per replay round."""
    n_replay_metric: int = 0
    """Beyond the paper: metric patterns (quarter to sixteenth notes at 60-180 bpm, seeds apart
    from validation and test) also played in each replay round; 0: random rhythms only."""
    n_val_rhythms: int = 16
    """Playable random rhythms for validation (their own seed)."""
    n_val_metric: int = 16
    """Metric patterns for validation (their own seed; strict and robust validation only)."""
    validation: Validation = "strict"
    """What picks each network's kept parameters (every eval_every steps): strict -- the
    paper's strict 10 ms cosine of the network playing the validation rhythms closed loop;
    beyond the paper, the same cosine on the nominal plant and the two corner plants
    (corner_spread, corner_delay_ms) combined by :func:`combine_plant_scores`: robust (their
    mean), worst (their minimum) or floor (the nominal cosine less the worse corner's
    shortfall below robust_floor); critic -- the mean training-critic score on the
    validation rhythms' windows (generated stick states), the trainer's default."""
    robust_floor: float = 0.95
    """--validation floor: corner cosine below which the nominal cosine is docked by the shortfall."""
    selection: Literal["random", "best"] = "random"
    """Network kept for inference: random (the paper: one of the N, seeded) or best (the highest
    kept validation score; beyond the paper)."""
    validation_history: bool = False
    """Beyond the paper, for selection studies: every validation also scores the corners (for
    any strict-type rule) and keeps its per-plant cosines and the networks' parameters, saved
    to checkpoints/validation_history.pt (docs/results/drum-selection/)."""
    n_test_random: int = 16
    """Held-out playable random rhythms (fixed seed, apart from training)."""
    n_test_metric: int = 16
    """Held-out metric patterns."""
    test_duration_ms: int = 10_000
    """Length of each held-out rhythm."""
    rhythm_file: Path | None = None
    """Real-world performance from a rhythm file (one onset in ms per line) instead of the
    generated human-like one."""
    plot_from_s: float = 20.0
    """Start of the 2 s shown in performance.png."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    # measured in docs/results/drum-quick-ablation/ (about 2.5 min on one shared core)
    "quick": {"batch_size": 128, "max_steps": 5000, "eval_every": 250, "replay_rounds": 9},
}

# Beyond the paper (docs/drum.md): short strokes from a critic aimed early in the bin,
# scored on the nominal and two corner plants, with exploration noise, and the best-validated
# network kept for inference instead of a random one; measured over the same 24 seeds at
# 10,000 steps (docs/results/drum-aim/) and at 2,500 (docs/results/drum-quick-recipe/).
_RECOMMENDED: dict[str, Any] = {"headroom": 1.5, "rebound_penalty": 0.5, "height_penalty": 0.5,
                                "corners": True, "validation": "strict", "explore_sigma": 2.0, "aim_ms": -1.5,
                                "selection": "best"}
RECIPES: Recipes = {
    "paper": {"paper": {}, "quick": {}},
    "recommended": {
        "paper": {**_RECOMMENDED, "batch_size": 128, "eval_every": 250, "max_steps": 10_000,
                  "replay_rounds": 19},
        # at 2,500 steps an aim of -1.0 ms did better than -1.5 (22 against 21 of 24 seeds), and twice
        # the validation rhythms kept better parameters (66 against 64 of 72 networks meet both goals)
        "quick": {**_RECOMMENDED, "aim_ms": -1.0, "n_val_rhythms": 32, "n_val_metric": 32, "max_steps": 2500,
                  "replay_rounds": 4},
    },
}

TEST_SEED = 30_000  # held-out rhythms: never a training or validation seed
REPLAY_METRIC_SEED = 1_000_000  # + 1000 * seed + stage: replayed metric patterns (n_replay_metric)


def config_for(budget: str, recipe: str = "paper", **overrides: Any) -> DrumExperimentConfig:
    """The preset of ``budget``, then ``recipe``'s settings for that budget, then ``overrides``."""
    cfg: DrumExperimentConfig = preset(DrumExperimentConfig, BUDGETS, budget, RECIPES, recipe, **overrides)
    return cfg


def validate(cfg: DrumExperimentConfig) -> None:
    require(cfg.budget, BUDGETS, [
        *training_checks(cfg),
        recipe_check(cfg.recipe, RECIPES),
        (min(cfg.n_train_rhythms, cfg.n_val_rhythms, cfg.n_test_random + cfg.n_test_metric) >= 1,
         "--n-train-rhythms, --n-val-rhythms and the test sets need at least one rhythm"),
        (cfg.critic in ("plain", "wide", "soft", "dense"), "--critic must be plain|wide|soft|dense"),
        (0 <= cfg.plant_spread < 1, "--plant-spread must be in [0, 1)"),
        (cfg.rebound_penalty >= 0 and cfg.rebound_ms >= 1,
         "--rebound-penalty must be >= 0 and --rebound-ms >= 1"),
        (cfg.plant_max_delay_ms >= 0, "--plant-max-delay-ms must be >= 0"),
        (cfg.plant_groups >= 1 and cfg.batch_size % cfg.plant_groups == 0,
         "--plant-groups must divide --batch-size"),
        (cfg.init_from is None or cfg.init_from.is_file(),
         f"--init-from {cfg.init_from}: no such file (an earlier run's checkpoints/cnt.pt)"),
        (0 <= cfg.plant_nominal_groups < cfg.plant_groups,
         "--plant-nominal-groups must be in [0, plant-groups)"),
        (cfg.kernel >= 1 and cfg.kernel % 2 == 1, "--kernel must be an odd number of bins"),
        (cfg.headroom >= 1.0, "--headroom must be >= 1 (the outputs must reach the plant's limit)"),
        (cfg.precision in ("float32", "bfloat16"), "--precision must be float32|bfloat16"),
        (cfg.validation in get_args(Validation), f"--validation must be {'|'.join(get_args(Validation))}"),
        (0 < cfg.robust_floor <= 1, "--robust-floor must be in (0, 1] (a cosine)"),
        (cfg.selection in ("random", "best"), "--selection must be random|best"),
        (not (cfg.validation_history and cfg.validation == "critic"),
         "--validation-history records closed-loop cosines: use it with a strict-type --validation"),
        (not (cfg.validation_history and cfg.resume),
         "--validation-history keeps its record in memory: it cannot continue a run (--resume); "
         "start again with --overwrite"),
        (cfg.height_penalty >= 0 and cfg.height_free >= 0, "--height-penalty and --height-free must be >= 0"),
        (cfg.strict_weight >= 0, "--strict-weight must be >= 0"),
        (abs(cfg.aim_ms) < cfg.task.bin_ms / 2,
         f"--aim-ms must lie inside the bin: |aim-ms| < {cfg.task.bin_ms / 2:g}"),
        *explore_checks(cfg.explore_sigma, cfg.explore_samples),
        (0 <= cfg.corner_spread < 1 and cfg.corner_delay_ms >= 0,
         "--corner-spread must be in [0, 1) and --corner-delay-ms >= 0"),
        (not (cfg.corners and (cfg.plant_spread or cfg.plant_max_delay_ms)),
         "--corners and --plant-spread/--plant-max-delay-ms are two kinds of plant randomisation: use one"),
        (cfg.n_val_metric >= 0, "--n-val-metric must be >= 0"),
        (cfg.replay_rounds >= 0 and cfg.n_replay_rhythms >= 1, "--replay-rounds must be >= 0, "
         "--n-replay-rhythms >= 1"),
        (cfg.n_replay_metric >= 0, f"--n-replay-metric must be >= 0, got {cfg.n_replay_metric}"),
        (cfg.test_duration_ms >= 1000 and cfg.test_duration_ms % cfg.task.window_ms == 0,
         "--test-duration-ms must be >= 1000 and a multiple of the 200 ms window"),
    ])
    if cfg.rhythm_file is not None:
        material.read_rhythm_file(cfg.rhythm_file, cfg.task)  # bad files fail before any work


class _PerRow(nn.Module):
    """Several policies played side by side: rows ``[k*R, (k+1)*R)`` go to policy k."""

    def __init__(self, policies: list[nn.Module]) -> None:
        super().__init__()
        self.policies = nn.ModuleList(policies)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([p(c) for p, c in zip(self.policies, x.chunk(len(self.policies)), strict=True)])


def sim_cosines(policies: list[Any], rhythms: list[material.Rhythm], tcfg: DrumConfig,
                plant: PlantParams | None = None) -> tuple[list[list[float]], task.Playback]:
    """Strict cosine of every policy on every rhythm (closed loop, state carried over, on
    ``plant``, default the nominal one): ``[policies][rhythms]``, and the playback (rows
    ``[k*R, (k+1)*R)``: policy k).  The rhythms must share one duration."""
    k, n, dur = len(policies), len(rhythms), rhythms[0].duration_ms
    player = _PerRow(policies) if k > 1 else policies[0]
    played = task.play(player, material.to_grid(rhythms, dur).repeat(k, 1), tcfg, plant)
    cos = [[task.strict_cosine(r.onsets_ms, played.onset_times(i * n + j), dur)
            for j, r in enumerate(rhythms)] for i in range(k)]
    return cos, played


def combine_plant_scores(per_plant: np.ndarray, rule: Validation, floor: float = 0.95) -> np.ndarray:
    """One validation score per network from ``per_plant: [networks, plants]``, the strict
    cosines on the nominal plant (column 0) and, for every rule but strict, the corner plants
    after it -> ``[networks]``.  strict: the nominal cosine (the paper's metric); robust: the
    mean over the plants; worst: their minimum; floor: the nominal cosine less
    ``max(0, floor - worst corner)``, i.e. the most accurate parameters whose corners stay
    above ``floor`` (beyond the paper: docs/drum.md, *Which parameters are kept*)."""
    if per_plant.ndim != 2 or (rule != "strict" and per_plant.shape[1] < 2):
        raise ValueError(f"per_plant must be [networks, plants] with corners for --validation {rule}, "
                         f"got shape {tuple(per_plant.shape)}")
    if rule == "strict":
        return per_plant[:, 0]
    if rule == "robust":
        return np.asarray(per_plant.mean(axis=1))
    if rule == "worst":
        return np.asarray(per_plant.min(axis=1))
    if rule == "floor":
        return np.asarray(per_plant[:, 0] - np.maximum(0.0, floor - per_plant[:, 1:].min(axis=1)))
    raise ValueError(f"no plant-score rule {rule!r}: strict|robust|worst|floor")


@dataclass
class ValidationHistory:
    """Every validation of a run (``--validation-history``): ``scores[v]: [networks, plants]``
    strict cosines (nominal, slow, fast) and ``params[v][i]``: network i's state dict then."""

    scores: list[list[list[float]]] = field(default_factory=list)
    params: list[list[dict[str, torch.Tensor]]] = field(default_factory=list)

    def save(self, path: Path) -> None:
        atomic_save({"kind": "cntrain-drum-validation-history", "scores": self.scores,
                     "params": self.params}, path)


def strict_val_score(rhythms: list[material.Rhythm], tcfg: DrumConfig,
                     plants: list[PlantParams] | None = None, rule: Validation = "robust",
                     floor: float = 0.95, history: ValidationHistory | None = None,
                     ) -> Callable[[list[nn.Module]], list[float]]:
    """The trainer's ``val_score`` for the strict-type ``--validation`` rules: the strict
    cosine of each network playing ``rhythms`` closed loop (:func:`sim_cosines`; the test's
    protocol on validation rhythms) instead of the mean critic score on fixed windows.
    Training itself (batches, critic, Eq. 1-3) is unchanged; only which parameters are kept
    as each network's best differs.  The dense critic's optimum is not the metric's: at the
    quick budget a higher validation critic score often went with a lower strict cosine
    (``docs/results/drum-quick-ablation/``).  With ``plants`` (nominal first, then the
    corners) the cosines on every plant are combined by ``rule``
    (:func:`combine_plant_scores`); without, the score is the nominal plant's.  ``history``
    records every call's per-plant cosines and the networks' parameters."""
    @torch.no_grad()
    def score(networks: list[nn.Module]) -> list[float]:
        per_plant = np.array([[float(np.mean(c)) for c in sim_cosines(networks, rhythms, tcfg, p)[0]]
                              for p in plants or [tcfg.plant]]).T  # [networks, plants]
        if history is not None:
            history.scores.append(per_plant.tolist())
            history.params.append([{k: v.detach().clone() for k, v in n.state_dict().items()}
                                   for n in networks])
        return [float(v) for v in combine_plant_scores(per_plant, rule if plants else "strict", floor)]
    return score


def replay_windows(trainer: CollaborativeTrainer, cfg: DrumExperimentConfig, stage: int) -> torch.Tensor:
    """The windows the current networks meet on ``n_replay_rhythms`` new training rhythms
    (and ``n_replay_metric`` metric patterns): ``[N * rhythms * windows, 32]`` (their own
    states at each window start)."""
    tcfg = cfg.task
    rhythms = material.random_rhythms(cfg.n_replay_rhythms, tcfg, seed=5000 + 100 * cfg.seed + stage)[0]
    if cfg.n_replay_metric:  # seeds >= 1e6: apart from validation's 2001 + seed and the test's
        rhythms += material.metric_patterns(cfg.n_replay_metric, tcfg, REPLAY_METRIC_SEED + 1000 * cfg.seed
                                            + stage, rhythms[0].duration_ms)
    nets = trainer.ensemble.networks()
    grid = material.to_grid(rhythms, rhythms[0].duration_ms).repeat(len(nets), 1)
    return task.play(_PerRow(nets), grid, tcfg).inputs.flatten(0, 1)


def evaluate(policies: list[Any], sim_set: list[material.Rhythm], performance: material.Rhythm,
             cfg: DrumExperimentConfig, latency_ms: float) -> tuple[list[dict[str, Any]], task.Playback]:
    """Rows ``{"sim", "real", "sim_ms_error", ...}`` per policy, and the playback of the
    performance on the mismatched plant (row k: policy k; for the plot)."""
    tcfg, k = cfg.task, len(policies)
    player = _PerRow(policies) if k > 1 else policies[0]
    sim_cos, sim = sim_cosines(policies, sim_set, tcfg)
    world = real.RealWorld()
    perf_grid = material.to_grid([performance], performance.duration_ms).repeat(k, 1)
    played = task.play(player, perf_grid, tcfg, real.real_plant(tcfg, world))
    rows = []
    n = len(sim_set)
    for i in range(k):
        produced = [sim.onset_times(i * n + j) for j in range(n)]
        cos = sim_cos[i]
        errs = [task.timing_error_ms(r.onsets_ms, p) for r, p in zip(sim_set, produced, strict=True)]
        breakdown = task.merge_breakdowns([task.onset_breakdown(r.onsets_ms, p, r.duration_ms, tcfg.bin_ms)
                                           for r, p in zip(sim_set, produced, strict=True)])
        matched = sum(m for _, m in errs)
        ms_error = sum(e * m for e, m in errs if m) / matched if matched else float("nan")
        n_rand = cfg.n_test_random
        onsets = played.onset_times(i)
        loud = played.loudness[i][played.loudness[i] > 0].numpy()
        audio = real.render(onsets, loud, performance.duration_ms, world)
        detected = real.detect(audio, world, latency_ms)
        rows.append({
            "sim": float(np.mean(cos)), "real": task.strict_cosine(performance.onsets_ms, detected,
                                                                 performance.duration_ms),
            "sim_ms_error": ms_error,
            "sim_random": float(np.mean(cos[:n_rand])) if n_rand else None,
            "sim_metric": float(np.mean(cos[n_rand:])) if len(cos) > n_rand else None,
            "sim_breakdown": breakdown,
            "real_plant_only": task.strict_cosine(performance.onsets_ms, onsets, performance.duration_ms),
            "real_ms_error": task.timing_error_ms(performance.onsets_ms, detected)[0],
            "real_onsets_played": int(len(onsets)), "real_onsets_detected": int(len(detected)),
        })
    return rows, played


def policy_network(cfg: DrumExperimentConfig, state: dict[str, torch.Tensor] | None = None) -> nn.Module:
    """A fresh policy of the run's architecture (``cfg.network``, ``hidden``, ``kernel``,
    ``precision``, ``headroom``), loaded with ``state`` (e.g. one recorded by
    ``--validation-history``) when given."""
    net = task.make_network(cfg.task, cfg.hidden, cfg.network, cfg.kernel, cfg.precision, cfg.headroom)
    if state is not None:
        net.load_state_dict(state)
    return net


def make_trainer(cfg: DrumExperimentConfig, history: ValidationHistory | None = None) -> CollaborativeTrainer:
    """The CNT trainer of a run (networks, critic, schedule and validation from ``cfg``),
    before any training: :func:`run` trains it; a finished run's checkpoint restores into it.
    ``history`` (with ``cfg.validation_history``) records every validation."""
    tcfg = cfg.task
    spread = task.PlantSpread.unless_nominal(cfg.plant_spread, cfg.plant_max_delay_ms, cfg.plant_groups,
                                            cfg.plant_nominal_groups)
    box = task.PlantCorners(cfg.corner_spread, cfg.corner_delay_ms)
    critic = task.make_critic(tcfg, cfg.critic, soft_weight=cfg.soft_weight, count_penalty=cfg.count_penalty,
                              continuation_ms=cfg.continuation_ms, wide_weight=cfg.wide_weight,
                              plant_spread=spread, rebound_penalty=cfg.rebound_penalty,
                              rebound_ms=cfg.rebound_ms, corners=box if cfg.corners else None,
                              height_penalty=cfg.height_penalty, height_free=cfg.height_free,
                              strict_weight=cfg.strict_weight, aim_ms=cfg.aim_ms)

    # strict validation: the same rhythms as the critic's validation windows, plus metric patterns
    val_score = None
    if cfg.validation != "critic":
        rhythms = (material.random_rhythms(cfg.n_val_rhythms, tcfg, seed=2000 + cfg.seed)[0]
                   + material.metric_patterns(cfg.n_val_metric, tcfg, 2000 + cfg.seed + 1))
        corners = cfg.validation != "strict" or cfg.validation_history
        plants = box.with_nominal(tcfg.plant) if corners else None
        val_score = strict_val_score(rhythms, tcfg, plants, cfg.validation, cfg.robust_floor, history)
    return CollaborativeTrainer(lambda: policy_network(cfg), critic, n_networks=cfg.n_networks, lr=cfg.lr,
                                batch_size=cfg.batch_size, seed=cfg.seed,
                                backend="loop" if cfg.network == "conv" else "auto", lr_schedule="cosine",
                                lr_final=cfg.lr_final, schedule_steps=cfg.max_steps, quiet=cfg.quiet,
                                selection=cfg.selection,
                                log_dir=cfg.out / "tb", val_score=val_score, explore_sigma=cfg.explore_sigma,
                                explore_samples=cfg.explore_samples)


def held_out_rhythms(cfg: DrumExperimentConfig) -> list[material.Rhythm]:
    """The held-out sim set: ``n_test_random`` playable random rhythms and ``n_test_metric``
    metric patterns of ``test_duration_ms`` (seed ``TEST_SEED``, apart from training)."""
    strokes = material.StrokeModel(duration_ms=cfg.test_duration_ms)
    return (material.random_rhythms(cfg.n_test_random, cfg.task, TEST_SEED, strokes)[0]
            + material.metric_patterns(cfg.n_test_metric, cfg.task, TEST_SEED + 1, cfg.test_duration_ms))


def run(cfg: DrumExperimentConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    validate(cfg)
    with output_folder(cfg) as t0:  # a failed run leaves nothing behind
        return _run(cfg, t0)


def _run(cfg: DrumExperimentConfig, t0: float) -> dict[str, Any]:
    tcfg = cfg.task
    pool = material.training_windows(cfg.n_train_rhythms, tcfg, seed=1000 + cfg.seed)
    val = material.training_windows(cfg.n_val_rhythms, tcfg, seed=2000 + cfg.seed)
    history = ValidationHistory() if cfg.validation_history else None
    trainer = make_trainer(cfg, history)
    ck = cfg.out / "checkpoints" / "cnt.pt"
    if cfg.resume and ck.exists():
        trainer.restore(ck)
    elif cfg.init_from is not None:
        trainer.init_from(cfg.init_from, kept=True)
    stages = cfg.replay_rounds + 1
    for stage in range(stages):
        last = stage == stages - 1
        budget = None if cfg.max_time_s is None else max(1.0, cfg.max_time_s * (stage + 1) / stages
                                                           - (time.perf_counter() - t0))
        steps = cfg.max_steps if last else cfg.max_steps * (stage + 1) // stages
        result = trainer.fit(pool, max_steps=max(1, steps), val_inputs=val, eval_every=cfg.eval_every,
                             patience=cfg.patience, max_time_s=budget, checkpoint_path=ck,
                             checkpoint_every=cfg.eval_every * 4)
        if result.stop_reason == "interrupted":
            raise KeyboardInterrupt(f"checkpoint saved to {ck}")
        if last or result.stop_reason == "patience":
            break
        pool = torch.cat([pool, replay_windows(trainer, cfg, stage)])
    t_train = time.perf_counter() - t0
    if history is not None:
        history.save(cfg.out / "checkpoints" / "validation_history.pt")
    sim_set = held_out_rhythms(cfg)
    if cfg.rhythm_file is not None:
        performance, source = material.read_rhythm_file(cfg.rhythm_file, tcfg), str(cfg.rhythm_file)
    else:
        performance, source = real.human_performance(tcfg), "generated (cntrain.tasks.drum_real.HumanModel)"
    latency = real.detection_latency_ms()
    nets = [n.eval() for n in result.networks]
    cnt_rows, cnt_play = evaluate(nets, sim_set, performance, cfg, latency)
    scripted = StrokeController(tcfg)
    script_rows, script_play = evaluate([scripted], sim_set, performance, cfg, latency)
    rows: dict[str, Any] = {f"theta{i + 1}": r for i, r in enumerate(cnt_rows)}
    rows["scripted"] = script_rows[0]
    rows["phi"] = {"sim": None, "real": None, "sim_ms_error": None,
                   "note": "impossible: no labels (no target commands exist to learn from)"}
    wall = time.perf_counter() - t0
    h = result.history
    curves = {f"theta{i + 1}": (h.samples, [v[i] for v in h.val_score]) for i in range(cfg.n_networks)}
    results: dict[str, Any] = {
        "experiment": "drum", "budget": cfg.budget, "metric": "strict 10 ms cosine similarity",
        "unit": "cosine", "rows": rows, "paper": PAPER, "wall_s": wall, "train_wall_s": t_train,
        "config": cfg, "cntrain_version": __version__, "machine": machine(),
        "chosen": f"theta{result.chosen + 1}",
        "steps": result.steps, "samples_seen": result.samples_seen, "stop_reason": result.stop_reason,
        "performance": {"source": source, "onsets": int(len(performance.onsets_ms)),
                        "duration_s": performance.duration_ms / 1000.0},
        "real_world": dataclasses.asdict(real.RealWorld()), "detector_latency_ms": latency,
        "sim_set": {"random": cfg.n_test_random, "metric": cfg.n_test_metric, "seed": TEST_SEED},
        "curves": curves,
    }
    y_label = {"strict": "validation strict cosine (closed loop)",
               "robust": "validation strict cosine (closed loop, mean over nominal + corners)",
               "worst": "validation strict cosine (closed loop, worst of nominal + corners)",
               "floor": f"validation strict cosine (nominal, docked below a corner {cfg.robust_floor:g})",
               "critic": f"validation critic score ({cfg.critic})"}[cfg.validation]
    plot_curves(cfg.out / "curves.png", curves, "samples seen", y_label,
                "Drum: CNT training")
    plot_performance(cfg.out / "performance.png", performance, cnt_play, result.chosen, script_play,
                     cfg.plot_from_s, tcfg)
    atomic_write_text(cfg.out / "table.md", table(results))
    write_json(cfg.out / "results.json", results)
    return results
