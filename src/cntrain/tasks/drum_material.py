"""Rhythms for the drum task (paper Section 4.4): training windows and test material.

All of this is **our** design (spec: ``shared/reference/drum.md``):

* *playable random rhythms* (:func:`random_rhythms`): random stroke sequences run through
  the plant -- rest (``u = 0``), lift at a random speed for a random time, strike down at a
  random speed until contact, repeat -- and the onsets they made; rhythms with an
  inter-onset interval under ``min_ioi_ms`` are drawn again.  Playable by construction,
  as in the paper.  Training uses their windows (with the stick state at each window
  start, :func:`training_windows`); tests use other seeds.
* *metric patterns* (:func:`metric_patterns`): quarter to sixteenth notes at 60-180 bpm with
  rests, kept where the interval is at least ``min_ioi_ms``.
* *rhythm files* (:func:`read_rhythm_file`): one onset time in ms per line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .drum_plant import DrumConfig, StickState, simulate
from .drum_policy import window_inputs

__all__ = ["StrokeModel", "Rhythm", "random_rhythms", "training_windows", "metric_patterns", "to_grid",
           "RhythmFileError", "read_rhythm_file"]


@dataclass(frozen=True)
class StrokeModel:
    """The random stroke sequences behind the playable rhythms."""

    duration_ms: int = 10_000
    """Length of one rhythm."""
    lift_ms: tuple[int, int] = (25, 120)
    """Range of a lift's duration."""
    lift_speed: tuple[float, float] = (5.0, 30.0)
    """Range of the lift command (rad/s)."""
    strike_speed: tuple[float, float] = (8.0, 30.0)
    """Range of the down-stroke command's magnitude (rad/s)."""
    strike_timeout_ms: int = 300
    """A down stroke that has not reached the head by then turns into a rest."""
    rest_probability: float = 0.5
    """Chance of a rest after a stroke."""
    rest_ms: tuple[int, int] = (0, 500)
    """Range of a rest's duration."""


@dataclass
class Rhythm:
    """Target onset times (ms, sorted) of one performance of ``duration_ms``."""

    onsets_ms: np.ndarray
    duration_ms: int


def to_grid(rhythms: list[Rhythm], duration_ms: int) -> Tensor:
    """0/1 per-ms targets ``[R, duration_ms]`` (onset at ``tau`` -> index ``floor(tau)``)."""
    grid = torch.zeros(len(rhythms), duration_ms)
    for r, rh in enumerate(rhythms):
        idx = np.floor(rh.onsets_ms).astype(np.int64)
        grid[r, torch.as_tensor(idx[(idx >= 0) & (idx < duration_ms)])] = 1.0
    return grid


def _uniform(lo_hi: tuple[float, float], m: int, g: torch.Generator) -> Tensor:
    return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * torch.rand(m, generator=g)


def _strokes(m: int, cfg: DrumConfig, model: StrokeModel,
             g: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
    """Run ``m`` random stroke sequences: onsets ``[m, T]`` (bool) and the state at each
    window start, ``phi, omega: [m, T / window_ms]``."""
    rest, lift, down = 0, 1, 2
    hold = cfg.hold_ms
    state = StickState.rest(m, 0.0)
    phase = torch.full((m,), lift)
    left = (_uniform(model.lift_ms, m, g) / hold).long()
    u = _uniform(model.lift_speed, m, g)
    onsets, phi0, omega0 = [], [], []
    for s in range(model.duration_ms // hold):
        if (s * hold) % cfg.window_ms == 0:
            phi0.append(state.phi.clone())
            omega0.append(state.omega.clone())
        trace = simulate(state, u.unsqueeze(-1).expand(m, hold), cfg)
        state = trace.state
        onsets.append(trace.onsets)
        left = left - 1
        contact = (phase == down) & (trace.phi == 0).any(-1)
        to_rest = (contact & (torch.rand(m, generator=g) < model.rest_probability)) | (
            (phase == down) & (left <= 0) & ~contact)
        to_lift = (contact & ~to_rest) | ((phase == rest) & (left <= 0))
        to_down = (phase == lift) & (left <= 0)
        phase = torch.where(to_rest, rest, torch.where(to_lift, lift, torch.where(to_down, down, phase)))
        u = torch.where(to_rest, 0.0, u)
        u = torch.where(to_lift, _uniform(model.lift_speed, m, g), u)
        u = torch.where(to_down, -_uniform(model.strike_speed, m, g), u)
        left = torch.where(to_rest, (_uniform(model.rest_ms, m, g) / hold).long(), left)
        left = torch.where(to_lift, (_uniform(model.lift_ms, m, g) / hold).long(), left)
        left = torch.where(to_down, model.strike_timeout_ms // hold, left)
    return torch.cat(onsets, -1), torch.stack(phi0, -1), torch.stack(omega0, -1)


def random_rhythms(n: int, cfg: DrumConfig, seed: int, model: StrokeModel | None = None,
                   with_states: bool = False) -> tuple[list[Rhythm], Tensor, Tensor]:
    """``n`` playable random rhythms (seeded), and with ``with_states`` the stick state at
    each window start (``phi, omega: [n, windows]``; empty tensors otherwise)."""
    model = model or StrokeModel()
    g = torch.Generator().manual_seed(seed)
    kept: list[Tensor] = []
    phis: list[Tensor] = []
    omegas: list[Tensor] = []
    while len(kept) < n:
        onsets, phi0, omega0 = _strokes(max(8, 2 * (n - len(kept))), cfg, model, g)
        for r in range(onsets.shape[0]):
            times = onsets[r].nonzero().squeeze(-1)
            if len(times) > 1 and int((times[1:] - times[:-1]).min()) < cfg.min_ioi_ms:
                continue
            if len(kept) < n:
                kept.append(times)
                phis.append(phi0[r])
                omegas.append(omega0[r])
    rhythms = [Rhythm(t.double().numpy(), model.duration_ms) for t in kept]
    if not with_states:
        return rhythms, torch.empty(0), torch.empty(0)
    return rhythms, torch.stack(phis), torch.stack(omegas)


def training_windows(n_rhythms: int, cfg: DrumConfig, seed: int, model: StrokeModel | None = None) -> Tensor:
    """Network inputs ``[n_rhythms * windows, 32]`` cut from playable random rhythms: the
    state the stroke sequence had at each window start and that window's target bins."""
    rhythms, phi0, omega0 = random_rhythms(n_rhythms, cfg, seed, model, with_states=True)
    duration = rhythms[0].duration_ms
    grid = to_grid(rhythms, duration)
    pad = torch.zeros(len(rhythms), cfg.lookahead_ms)
    bins = torch.cat([grid, pad], -1).view(len(rhythms), -1, cfg.bin_ms).amax(-1)
    span = cfg.n_bins + cfg.n_lookahead_bins
    rows = []
    for w in range(duration // cfg.window_ms):
        st = StickState(phi0[:, w], omega0[:, w], torch.zeros(len(rhythms), 0))
        rows.append(window_inputs(st, bins[:, w * cfg.n_bins : w * cfg.n_bins + span], cfg))
    return torch.cat(rows, 0)


def metric_patterns(n: int, cfg: DrumConfig, seed: int, duration_ms: int = 10_000,
                    rest_probability: float = 0.25, start_ms: float = 250.0) -> list[Rhythm]:
    """``n`` metric patterns: a pulse of quarter, eighth or sixteenth notes at 60-180 bpm
    (seeded draws; kept when the interval is >= ``min_ioi_ms``), each note dropped with
    ``rest_probability`` (rests)."""
    rng = np.random.default_rng(seed)
    out: list[Rhythm] = []
    while len(out) < n:
        bpm, per_beat = float(rng.integers(60, 181)), int(rng.choice([1, 2, 4]))
        ioi = 60_000.0 / (bpm * per_beat)
        if ioi < cfg.min_ioi_ms:
            continue
        times = np.arange(start_ms, duration_ms - cfg.lookahead_ms, ioi)
        times = times[rng.random(len(times)) >= rest_probability]
        out.append(Rhythm(np.floor(times), duration_ms))
    return out


class RhythmFileError(ValueError):
    """A rhythm file that cannot be used; the message names the file and line."""


MAX_ONSET_MS = 600_000.0
"""Latest onset a rhythm file may hold (10 minutes): a performance is simulated per ms."""


def read_rhythm_file(path: str | Path, cfg: DrumConfig | None = None) -> Rhythm:
    """Read a rhythm: one onset time in ms per line (first field; ``#`` starts a comment,
    blank lines are skipped), non-negative and in non-decreasing order.  The duration is
    the last onset plus one second, rounded up to whole 200 ms windows; onsets lie in
    ``[0, MAX_ONSET_MS]``."""
    path = Path(path)
    if path.is_dir():
        raise RhythmFileError(f"{path} is a folder; pass a rhythm file (one onset time in ms per line)")
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError:
        raise RhythmFileError(f"{path}: not a text file (expected one onset time in ms per line)") from None
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise RhythmFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    times: list[float] = []
    for no, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        field = text.split()[0].rstrip(",;")
        try:
            t = float(field)
        except ValueError:
            raise RhythmFileError(f"{path} line {no}: cannot read {field!r} as an onset time in ms") from None
        if not np.isfinite(t) or t < 0:
            raise RhythmFileError(f"{path} line {no}: onset time {field} ms is negative or not finite")
        if t > MAX_ONSET_MS:
            raise RhythmFileError(f"{path} line {no}: onset time {t:g} ms is beyond the longest rhythm "
                                  f"supported ({MAX_ONSET_MS:g} ms = 10 min); times are in ms")
        if times and t < times[-1]:
            raise RhythmFileError(f"{path} line {no}: onset {t:g} ms comes before the previous onset "
                                  f"{times[-1]:g} ms (onsets must be in time order)")
        times.append(t)
    window = (cfg or DrumConfig()).window_ms
    duration = int(np.ceil(((times[-1] if times else 0.0) + 1000.0) / window) * window)
    return Rhythm(np.asarray(times, dtype=np.float64), duration)
