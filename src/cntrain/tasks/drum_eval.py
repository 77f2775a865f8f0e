"""Closed-loop play and the drum experiment's evaluation (paper Section 4.4, Table 6).

A policy plays a performance window after window (:func:`play`): every 200 ms it gets the
measured stick state and the target bins, and its 40 commands run on the plant, whose state
carries over.  :func:`sim_cosines` scores policies on rhythms of the nominal plant (strict
validation and the "sim" column); :func:`evaluate_policies` gives Table 6's row of each
policy: the held-out sim set (:func:`held_out_rhythms`) and the "real" stand-in (the
mismatched plant, audio and onset detection of :mod:`cntrain.tasks.drum_real`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from . import drum_material as material
from . import drum_real as real
from .drum_metrics import merge_breakdowns, onset_breakdown, strict_cosine, timing_error_ms
from .drum_plant import DrumConfig, PlantParams, StickState, commands_to_ms, simulate
from .drum_policy import Policy, window_inputs

__all__ = ["Playback", "play", "PerRow", "sim_cosines", "HELD_OUT_SEED", "held_out_rhythms",
           "evaluate_policies"]

HELD_OUT_SEED = 30_000
"""Seed of the held-out sim set (never a training or validation seed)."""


@dataclass
class Playback:
    """Result of :func:`play`: ``loudness, phi: [R, T]`` per ms (onsets where loudness > 0)
    and the policy's inputs ``inputs: [R, windows, 32]``."""

    loudness: Tensor
    phi: Tensor
    inputs: Tensor

    def onset_times(self, r: int) -> np.ndarray:
        """Onset times (ms) of performance ``r``."""
        return (self.loudness[r] > 0).nonzero().squeeze(-1).double().numpy()


@torch.no_grad()
def play(policy: Policy, targets: Tensor, cfg: DrumConfig, params: PlantParams | None = None,
         start_phi: float = 0.0) -> Playback:
    """Play ``targets: [R, T]`` (0/1 per ms, ``T`` a multiple of ``window_ms``) window after
    window: every ``window_ms`` the policy gets the measured state and the target bins of
    the window and look-ahead, and its commands run on the plant (``params``: default the
    nominal one); the state (and any delayed commands) carries over.  Sticks start at rest."""
    p = params or cfg.plant
    r, t_len = targets.shape
    if t_len % cfg.window_ms:
        raise ValueError(f"performance length {t_len} ms is not a multiple of {cfg.window_ms} ms")
    pad = torch.zeros(r, cfg.lookahead_ms, dtype=targets.dtype)
    bins = torch.cat([targets, pad], -1).view(r, -1, cfg.bin_ms).amax(-1).float()  # [R, bins]
    state = StickState.rest(r, start_phi, p.delay_ms)
    louds, phis, inputs = [], [], []
    span = cfg.n_bins + cfg.n_lookahead_bins
    for w in range(t_len // cfg.window_ms):
        x = window_inputs(state, bins[:, w * cfg.n_bins : w * cfg.n_bins + span], cfg)
        inputs.append(x)
        u = policy(x)
        trace = simulate(state, commands_to_ms(u, cfg), cfg, p)
        louds.append(trace.loudness)
        phis.append(trace.phi)
        state = trace.state
    return Playback(torch.cat(louds, -1), torch.cat(phis, -1), torch.stack(inputs, 1))


class PerRow(nn.Module):
    """Several policies played side by side: rows ``[k*R, (k+1)*R)`` go to policy k."""

    def __init__(self, policies: list[nn.Module]) -> None:
        super().__init__()
        self.policies = nn.ModuleList(policies)

    def forward(self, x: Tensor) -> Tensor:
        return torch.cat([p(c) for p, c in zip(self.policies, x.chunk(len(self.policies)), strict=True)])


def sim_cosines(policies: list[Any], rhythms: list[material.Rhythm], cfg: DrumConfig,
                plant: PlantParams | None = None) -> tuple[list[list[float]], Playback]:
    """Strict cosine of every policy on every rhythm (closed loop, state carried over, on
    ``plant``, default the nominal one): ``[policies][rhythms]``, and the playback (rows
    ``[k*R, (k+1)*R)``: policy k).  The rhythms must share one duration."""
    k, n, dur = len(policies), len(rhythms), rhythms[0].duration_ms
    player = PerRow(policies) if k > 1 else policies[0]
    played = play(player, material.to_grid(rhythms, dur).repeat(k, 1), cfg, plant)
    cos = [[strict_cosine(r.onsets_ms, played.onset_times(i * n + j), dur)
            for j, r in enumerate(rhythms)] for i in range(k)]
    return cos, played


def held_out_rhythms(n_random: int, n_metric: int, duration_ms: int,
                     cfg: DrumConfig) -> list[material.Rhythm]:
    """The held-out sim set: ``n_random`` playable random rhythms and ``n_metric`` metric
    patterns of ``duration_ms`` each (seeds ``HELD_OUT_SEED`` and ``HELD_OUT_SEED + 1``)."""
    strokes = material.StrokeModel(duration_ms=duration_ms)
    return (material.random_rhythms(n_random, cfg, HELD_OUT_SEED, strokes)[0]
            + material.metric_patterns(n_metric, cfg, HELD_OUT_SEED + 1, duration_ms))


def evaluate_policies(policies: list[Any], sim_set: list[material.Rhythm], n_random: int,
                      performance: material.Rhythm, cfg: DrumConfig,
                      latency_ms: float) -> tuple[list[dict[str, Any]], Playback]:
    """Table 6's row of every policy, ``{"sim", "real", "sim_ms_error", ...}``, on the sim set
    (its first ``n_random`` rhythms random, the rest metric patterns) and the performance on
    the stand-in; and the playback of the performance on the mismatched plant (row k: policy k)."""
    k = len(policies)
    player = PerRow(policies) if k > 1 else policies[0]
    sim_cos, sim = sim_cosines(policies, sim_set, cfg)
    world = real.RealWorld()
    perf_grid = material.to_grid([performance], performance.duration_ms).repeat(k, 1)
    played = play(player, perf_grid, cfg, real.real_plant(cfg, world))
    rows = []
    n = len(sim_set)
    for i in range(k):
        produced = [sim.onset_times(i * n + j) for j in range(n)]
        cos = sim_cos[i]
        errs = [timing_error_ms(r.onsets_ms, p) for r, p in zip(sim_set, produced, strict=True)]
        breakdown = merge_breakdowns([onset_breakdown(r.onsets_ms, p, r.duration_ms, cfg.bin_ms)
                                      for r, p in zip(sim_set, produced, strict=True)])
        matched = sum(m for _, m in errs)
        ms_error = sum(e * m for e, m in errs if m) / matched if matched else float("nan")
        onsets = played.onset_times(i)
        loud = played.loudness[i][played.loudness[i] > 0].numpy()
        audio = real.render(onsets, loud, performance.duration_ms, world)
        detected = real.detect(audio, world, latency_ms)
        rows.append({
            "sim": float(np.mean(cos)), "real": strict_cosine(performance.onsets_ms, detected,
                                                            performance.duration_ms),
            "sim_ms_error": ms_error,
            "sim_random": float(np.mean(cos[:n_random])) if n_random else None,
            "sim_metric": float(np.mean(cos[n_random:])) if len(cos) > n_random else None,
            "sim_breakdown": breakdown,
            "real_plant_only": strict_cosine(performance.onsets_ms, onsets, performance.duration_ms),
            "real_ms_error": timing_error_ms(performance.onsets_ms, detected)[0],
            "real_onsets_played": int(len(onsets)), "real_onsets_detected": int(len(detected)),
        })
    return rows, played
