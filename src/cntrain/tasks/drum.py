"""Drum strikes with millisecond timing (paper Section 4.4, Table 6): the task.

A network maps a 200 ms window of desired onsets (and the stick's state) to 40 motor
velocity commands for the drumstick of :mod:`cntrain.tasks.drum_plant` (a plant of **our**
choosing: the paper does not describe its robot).  Conventions, all ours:

* time is in ms; the plant step ``t`` covers ``[t, t+1)`` and an onset there is at time ``t``;
  an onset at time ``tau`` falls in bin ``floor(tau / bin_ms)``;
* input ``x: [B, 32]`` and the network: :mod:`cntrain.tasks.drum_policy`;
* **evaluation metric** (the paper's, strict): :mod:`cntrain.tasks.drum_metrics`;
* **training critic** (ours; ranking needs signal): :mod:`cntrain.tasks.drum_critic`;
* training and test material: :mod:`cntrain.tasks.drum_material`; closed-loop play and
  Table 6's evaluation: :mod:`cntrain.tasks.drum_eval`; the "real world" stand-in:
  :mod:`cntrain.tasks.drum_real`.

:func:`task` puts them together as a :class:`~cntrain.tasks.base.Task`; this module also
re-exports the names of those modules that a user of the task needs.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .base import Task
from .drum_critic import PlantCorners, make_critic, rebounds, train_cosine
from .drum_eval import (
    HELD_OUT_SEED,
    PerRow,
    Playback,
    evaluate_policies,
    held_out_rhythms,
    play,
    sim_cosines,
)
from .drum_material import training_windows
from .drum_metrics import merge_breakdowns, onset_breakdown, strict_cosine, timing_error_ms
from .drum_plant import DrumConfig
from .drum_policy import ConvPolicy, Policy, make_network, window_inputs
from .drum_real import detection_latency_ms, human_performance

__all__ = ["task", "PAPER", "TRAIN_RHYTHMS", "TRAIN_SEED", "Policy", "Playback", "PlantCorners", "PerRow",
           "ConvPolicy", "window_inputs", "train_cosine", "make_critic", "rebounds", "strict_cosine",
           "onset_breakdown", "merge_breakdowns", "timing_error_ms", "play", "sim_cosines", "make_network",
           "held_out_rhythms", "evaluate_policies", "HELD_OUT_SEED"]

PAPER = {"cnt": {"sim": 1.0, "real": 0.86}}
"""Table 6 of the paper: cosine similarity of CNT's strikes (one network), simulation / real robot."""

TRAIN_RHYTHMS = 512
"""Playable random rhythms (10 s each) whose windows :func:`task` trains on by default."""
TRAIN_SEED = 1000
"""Their seed (the experiment's ``derive_seed(seed, "drum_train")`` for seed 0)."""


def task(cfg: DrumConfig | None = None, *, windows: Tensor | None = None, hidden: Sequence[int] = (48, 48),
         headroom: float = 1.0, aim_ms: float = 0.0, rebound_penalty: float = 0.0,
         height_penalty: float = 0.0, corners: bool = False, n_test: int = 16,
         test_duration_ms: int = 10_000) -> Task:
    """The drum task: training windows, the dense critic, the conv policy and Table 6's metrics.

    ``windows: [M, 32]`` are the training inputs that ``sample`` draws from (uniformly, with
    the generator); default: the windows of ``TRAIN_RHYTHMS`` playable random rhythms (seed
    ``TRAIN_SEED``), made on the first draw.  ``hidden`` and ``headroom`` shape the policy
    (:func:`make_network`), ``aim_ms``, ``rebound_penalty``, ``height_penalty`` and
    ``corners`` (:class:`PlantCorners` at their defaults) the critic (:func:`make_critic`).
    ``evaluate(net)`` plays ``n_test`` held-out random rhythms and as many metric patterns of
    ``test_duration_ms`` on the nominal plant ("sim") and the generated 3-minute performance on
    the stand-in ("real"), and returns Table 6's figures of that network."""
    cfg = cfg or DrumConfig()
    pool: list[Tensor] = [] if windows is None else [windows]

    def sample(batch_size: int, gen: torch.Generator) -> Tensor:
        if not pool:
            pool.append(training_windows(TRAIN_RHYTHMS, cfg, TRAIN_SEED))
        return pool[0][torch.randint(len(pool[0]), (batch_size,), generator=gen)]

    def evaluate(net: nn.Module) -> dict[str, float]:
        sim_set = held_out_rhythms(n_test, n_test, test_duration_ms, cfg)
        rows, _ = evaluate_policies([net], sim_set, n_test, human_performance(cfg), cfg,
                                    detection_latency_ms())
        return {k: float(v) for k, v in rows[0].items() if isinstance(v, int | float)}

    critic = make_critic(cfg, aim_ms, rebound_penalty, height_penalty, PlantCorners() if corners else None)
    return Task("drum", sample=sample, critic=critic,
                make_network=lambda: make_network(cfg, hidden, headroom), evaluate=evaluate, paper=PAPER)
