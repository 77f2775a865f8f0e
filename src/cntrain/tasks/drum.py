"""Drum strikes with millisecond timing (paper Section 4.4, Table 6): inputs, scores, playback.

A network maps a 200 ms window of desired onsets (and the stick's state) to 40 motor
velocity commands for the drumstick of :mod:`cntrain.tasks.drum_plant` (a plant of **our**
choosing: the paper does not describe its robot).  Conventions, all ours:

* time is in ms; the plant step ``t`` covers ``[t, t+1)`` and an onset there is at time ``t``;
  an onset at time ``tau`` falls in bin ``floor(tau / bin_ms)``;
* input ``x: [B, 32]`` = ``(phi / phi_max, omega / command_scale, 20 bins of the window,
  10 bins of the next 100 ms)``; output ``y: [B, 40]`` commands in rad/s;
* **evaluation metric** (the paper's, strict): produced onsets counted into 10 ms bins,
  cosine against the 0/1 target bins -- an onset outside its target's bin is wrong, however
  close (:func:`strict_cosine`); 1 when both are empty, 0 when exactly one is;
* **training critic** (ours; ranking needs signal): see :func:`make_critic`.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from ..nets import Affine, mlp
from .drum_plant import DrumConfig, PlantParams, StickState, commands_to_ms, simulate

__all__ = ["CriticKind", "Precision", "Policy", "Playback", "PlantSpread", "PlantCorners",
           "window_inputs", "train_cosine", "make_critic", "window_strict_cosine", "rebounds",
           "strict_cosine", "onset_breakdown", "merge_breakdowns",
           "timing_error_ms", "play", "make_network"]

CriticKind = Literal["plain", "wide", "soft", "dense"]
Precision = Literal["float32", "bfloat16"]
Policy = Callable[[Tensor], Tensor]  # x: [B, n_inputs] -> commands [B, n_commands]


def window_inputs(state: StickState, bins: Tensor, cfg: DrumConfig) -> Tensor:
    """Network input ``[B, 32]`` from the state and ``bins: [B, 30]`` (0/1: window + look-ahead)."""
    head = torch.stack([state.phi / cfg.phi_max, state.omega / cfg.command_scale], dim=-1)
    return torch.cat([head, bins.to(head.dtype)], dim=-1)


def _cos(a: Tensor, b: Tensor) -> Tensor:
    """Cosine over the last dim with the empty conventions: 1 if both are zero, 0 if one is."""
    na, nb = a.norm(dim=-1), b.norm(dim=-1)
    cos = (a * b).sum(-1) / (na * nb).clamp_min(1e-12)
    both_empty = (na == 0) & (nb == 0)
    return torch.where(both_empty, 1.0, torch.where((na == 0) | (nb == 0), 0.0, cos))


@functools.lru_cache(maxsize=16)
def _kernels(n_bins: int, bin_ms: int, length: int, sigma: float,
             aim_ms: float = 0.0) -> tuple[Tensor, Tensor]:
    """``(bumps [n_bins, length], smooth [length, length])``: a Gaussian bump of width
    ``sigma`` ms at each bin centre moved by ``aim_ms``, and the matrix that puts one on every ms."""
    t = torch.arange(length, dtype=torch.float32)
    centres = torch.arange(n_bins, dtype=torch.float32) * bin_ms + (bin_ms - 1) / 2 + aim_ms
    bumps = torch.exp(-((t - centres[:, None]) ** 2) / (2 * sigma**2))
    smooth = torch.exp(-((t[:, None] - t[None, :]) ** 2) / (2 * sigma**2))
    return _flush_subnormal(bumps), _flush_subnormal(smooth)


def _flush_subnormal(kernel: Tensor) -> Tensor:
    """Kernel values below the smallest normal float (the far tails, < 1.2e-38) set to 0:
    no visible change in any score, but subnormal operands make the products ~10x slower."""
    return torch.where(kernel < torch.finfo(kernel.dtype).tiny, 0.0, kernel)


def _smooth(produced: Tensor, smooth: Tensor) -> Tensor:
    """``produced @ smooth`` (``[M, T] @ [T, T]``), accumulated in float64: a faint train
    times the kernel's far tails makes subnormal float32 products, which are ~5x slower."""
    return (produced.double() @ smooth.double()).to(produced.dtype)


def train_cosine(target_bins: Tensor, produced: Tensor, cfg: DrumConfig, sigma: float,
                 floor: float | None = None, aim_ms: float = 0.0) -> Tensor:
    """Smoothed cosine of one window: targets (``target_bins: [M, n_bins]`` 0/1, a Gaussian
    bump of width ``sigma`` ms at each bin centre) against ``produced: [M, T]`` (a per-ms
    train, e.g. 0/1 onsets, each ms smoothed by the same bump) -> ``[M]``.

    With ``floor``, the produced train's norm in the denominator is at least ``floor``
    times the target's, so a faint train of the right shape scores ``amplitude / floor``,
    not 1; windows without targets then score ``1 - min(1, |produced| / (floor |bump|))``.
    ``aim_ms`` moves the target bumps from the bin centre (negative: earlier in the bin)."""
    bumps, smooth = _kernels(target_bins.shape[-1], cfg.bin_ms, produced.shape[-1], float(sigma),
                             float(aim_ms))
    target, made = target_bins.to(produced.dtype) @ bumps, _smooth(produced, smooth)
    if floor is None:
        return _cos(target, made)
    nt, nm = target.norm(dim=-1), made.norm(dim=-1)
    bump = bumps[0].norm()
    cos = (target * made).sum(-1) / (nt * torch.maximum(nm, floor * nt)).clamp_min(1e-12)
    return torch.where(nt == 0, 1.0 - (nm / (floor * bump)).clamp(max=1.0), cos)


@dataclass(frozen=True)
class PlantSpread:
    """Domain randomisation of the training critic's plant (beyond the paper).

    Each critic call splits its B windows into ``groups`` equal groups; every group is
    played on its own plant: ``tau_s``, ``restitution`` and ``u_max`` of the nominal one
    each scaled by an independent ``U[1 - spread, 1 + spread]``, and an actuation delay
    drawn from ``{0, ..., max_delay_ms}``.  The N networks of one window always share its
    plant, so Eq. 1-3 still compare like with like.  The draws are seeded by the bytes of
    ``x``, so a critic call is a pure function of its inputs (resumed runs repeat them)."""

    spread: float = 0.2
    """Relative half-width of the uniform factors on tau, restitution and the command limit."""
    max_delay_ms: int = 3
    """Largest actuation delay drawn (ms)."""
    groups: int = 16
    """Plants per critic call (B must be a multiple)."""
    nominal_groups: int = 0
    """Of those, how many play the nominal plant itself (the first ones; 0: all random)."""

    def __post_init__(self) -> None:
        if not 0 <= self.spread < 1:
            raise ValueError(f"plant spread must be in [0, 1), got {self.spread!r}")
        if self.max_delay_ms < 0 or self.groups < 1:
            raise ValueError(f"plant max_delay_ms must be >= 0 and groups >= 1, got {self}")
        if not 0 <= self.nominal_groups < self.groups:
            raise ValueError(f"plant nominal_groups must be in [0, groups={self.groups}), "
                             f"got {self.nominal_groups!r}")

    @staticmethod
    def unless_nominal(spread: float, max_delay_ms: int, groups: int,
                       nominal_groups: int = 0) -> PlantSpread | None:
        """The randomisation, or None when it leaves the plant nominal (no spread, no delay)."""
        if not (spread or max_delay_ms):
            return None
        return PlantSpread(spread, max_delay_ms, groups, nominal_groups)

    def describe(self) -> str:
        nominal = f", {self.nominal_groups} of them nominal" if self.nominal_groups else ""
        return (f"tau, restitution, limit x U[{1 - self.spread:g}, {1 + self.spread:g}], "
                f"delay 0-{self.max_delay_ms} ms, {self.groups} per batch{nominal}")

    def draw(self, nominal: PlantParams, x: Tensor) -> list[PlantParams]:
        """``groups`` plants for the windows ``x: [B, in]`` (seeded by x's bytes)."""
        gen = torch.Generator().manual_seed(zlib.crc32(x.detach().cpu().numpy().tobytes()))
        f = 1 + self.spread * (2 * torch.rand(self.groups, 3, generator=gen, dtype=torch.float64) - 1)
        delays = torch.randint(0, self.max_delay_ms + 1, (self.groups,), generator=gen)
        return [dataclasses.replace(nominal, tau_s=nominal.tau_s * float(f[g, 0]),
                                    restitution=nominal.restitution * float(f[g, 1]),
                                    u_max=nominal.u_max * float(f[g, 2]), delay_ms=int(delays[g]))
                if g >= self.nominal_groups else nominal for g in range(self.groups)]


@dataclass(frozen=True)
class PlantCorners:
    """Robust critic (beyond the paper): every window is also played on the two corners of
    a mismatch box that bound a stroke's timing, and its score is the mean over the nominal
    plant and both corners.

    ``slow``: ``tau_s x (1 + spread)``, ``restitution x (1 - spread)``, ``u_max x (1 - spread)``
    and a ``delay_ms`` actuation delay (the motor slower, weaker and late); ``fast``: the
    opposite factors and no delay.  Unlike :class:`PlantSpread` the plants are fixed, and
    every window meets all three, so a stroke that only works on the nominal plant loses
    on every window instead of on the windows that drew a far plant."""

    spread: float = 0.2
    """Relative half-width of the box on tau, restitution and the command limit."""
    delay_ms: int = 2
    """Actuation delay of the slow corner (ms)."""

    def __post_init__(self) -> None:
        if not 0 <= self.spread < 1 or self.delay_ms < 0:
            raise ValueError(f"corner spread must be in [0, 1) and delay_ms >= 0, got {self}")

    def plants(self, nominal: PlantParams) -> list[PlantParams]:
        """``[slow, fast]`` around ``nominal``."""
        def corner(sign: int, delay_ms: int) -> PlantParams:
            s = sign * self.spread
            return dataclasses.replace(nominal, tau_s=nominal.tau_s * (1 + s), delay_ms=delay_ms,
                                       restitution=nominal.restitution * (1 - s),
                                       u_max=nominal.u_max * (1 - s))
        return [corner(1, self.delay_ms), corner(-1, 0)]

    def with_nominal(self, nominal: PlantParams) -> list[PlantParams]:
        """``[nominal, slow, fast]``: the plants the critic and robust validation average over."""
        return [nominal, *self.plants(nominal)]

    def describe(self) -> str:
        return (f"mean over nominal, slow (tau x{1 + self.spread:g}, restitution and limit "
                f"x{1 - self.spread:g}, delay {self.delay_ms} ms) and fast corner")


def _simulate_groups(state: StickState, u_ms: Tensor, cfg: DrumConfig, plants: list[PlantParams],
                     n: int) -> tuple[Tensor, Tensor, Tensor]:
    """``u_ms: [n * b, T]`` (network-major) played with window ``j`` of every network on
    ``plants[j * len(plants) // b]``; returns ``phi, omega, loudness: [n * b, T]``."""
    b = u_ms.shape[0] // n
    size = b // len(plants)
    out = [torch.empty(n, b, u_ms.shape[1]) for _ in range(3)]
    phi0, omega0, u = state.phi.view(n, b), state.omega.view(n, b), u_ms.view(n, b, -1)
    for g, p in enumerate(plants):
        sl = slice(g * size, (g + 1) * size)
        st = StickState(phi0[:, sl].reshape(-1), omega0[:, sl].reshape(-1), torch.zeros(n * size, p.delay_ms))
        trace = simulate(st, u[:, sl].reshape(n * size, -1), cfg, p)
        for o, t in zip(out, (trace.phi, trace.omega, trace.loudness), strict=True):
            o[:, sl] = t.view(n, size, -1)
    phi, omega, loud = (o.view(n * b, -1) for o in out)
    return phi, omega, loud


def make_critic(cfg: DrumConfig, kind: CriticKind = "dense", wide_sigma_ms: float = 20.0,
                soft_height: float = 0.1, soft_sigma_ms: float = 3.0, soft_floor: float = 0.5,
                soft_weight: float = 0.5, continuation_ms: int = 50, count_penalty: float = 0.25,
                wide_weight: float = 1.0, plant_spread: PlantSpread | None = None,
                rebound_penalty: float = 0.0, rebound_ms: int = 20,
                corners: PlantCorners | None = None, height_penalty: float = 0.0,
                height_free: float = 0.2, strict_weight: float = 0.0,
                aim_ms: float = 0.0) -> Callable[[Tensor, Tensor], Tensor]:
    """Training critic ``critic(x: [B, 32], y: [N, B, 40]) -> [N, B]`` (higher is better).

    Each of the N * B command windows is played on the nominal plant from the state in x;
    what it produced is scored against the window's target bins:

    * ``plain``: smoothed cosine of onset trains (bumps of ``sigma_ms``) -- ties all
      networks that do not strike yet (score 0), and all silent ones on empty windows;
    * ``wide``: the same with bumps of ``wide_sigma_ms``;
    * ``soft``: the targets against a *soft strike train*
      ``relu(-omega) / command_scale * exp(-phi / soft_height)`` (downward speed near the
      head; non-zero before any onset), bumps of ``soft_sigma_ms``, with the amplitude
      floor ``soft_floor`` (see :func:`train_cosine`) so hovering slowly near the head at
      the right time does not score like a strike;
    * ``dense`` (default): ``plain + wide_weight * wide + soft_weight * soft``.

    Every kind but ``plain`` and ``wide`` also loses ``count_penalty`` per onset more or
    fewer than the targets (bounces and double strikes hardly change a smoothed cosine).
    Beyond the paper, every kind can also lose ``rebound_penalty`` per onset that follows
    another within ``rebound_ms`` (:func:`rebounds`: a sounding rebound; unlike the count
    penalty, a missed target elsewhere in the window does not cancel it).
    With ``corners`` (beyond the paper) the score is the mean over the nominal plant and the
    two corner plants (:class:`PlantCorners`).
    Beyond the paper, ``height_penalty`` costs that much per radian of the stick's mean height
    above ``height_free`` over the played window: a preference for short strokes, whose timing
    depends less on the plant (a stroke's travel time is what a slower or weaker motor
    stretches; from 0.2 rad a full-speed stroke takes 18 ms on the nominal plant).
    Beyond the paper, ``strict_weight`` adds that multiple of the window's *strict* cosine
    (:func:`window_strict_cosine`: the evaluation metric's 10 ms bins on this window), so an
    onset 1 ms outside its bin ranks below one just inside, which the smoothed terms barely
    tell apart.
    Beyond the paper, ``aim_ms`` moves the target bumps of the smoothed terms from the centre of
    each 10 ms bin (negative: earlier), so the critic prefers strikes early in their bins and a
    plant that delivers them late (a slower motor, an actuation delay) leaves them inside.

    The window's end state matters for the next one, so the plant runs ``continuation_ms``
    further with ``u = 0`` and the score covers that stretch too (against the look-ahead
    bins): a stroke left heading for the head, or a strike due early in the next window
    that was not prepared, costs here.
    """
    if kind not in ("plain", "wide", "soft", "dense"):
        raise ValueError(f"critic kind must be plain|wide|soft|dense, got {kind!r}")
    if not 0 <= continuation_ms <= cfg.lookahead_ms or continuation_ms % cfg.bin_ms:
        raise ValueError(f"continuation_ms must be a multiple of {cfg.bin_ms} in [0, {cfg.lookahead_ms}]")
    if corners is not None and plant_spread is not None:
        raise ValueError("use one of plant_spread (random plants) and corners (fixed plants), not both")
    if not abs(aim_ms) < cfg.bin_ms / 2:
        raise ValueError(f"aim_ms must lie inside the bin: |aim_ms| < {cfg.bin_ms / 2}, got {aim_ms!r}")

    def score_trace(bins: Tensor, phi: Tensor, omega: Tensor, loud: Tensor) -> Tensor:
        """``bins: [R, bins]`` against one played trace (``[R, T]`` each) -> ``[R]``."""
        score = torch.zeros(bins.shape[0])
        onsets = (loud > 0).to(phi.dtype)
        if kind in ("plain", "dense"):
            score = score + train_cosine(bins, onsets, cfg, cfg.sigma_ms, aim_ms=aim_ms)
        if kind == "wide" or (kind == "dense" and wide_weight):
            weight = wide_weight if kind == "dense" else 1.0
            score = score + weight * train_cosine(bins, onsets, cfg, wide_sigma_ms, aim_ms=aim_ms)
        if kind in ("soft", "dense"):
            soft = (-omega).clamp_min(0) / cfg.command_scale * torch.exp(-phi / soft_height)
            weight = soft_weight if kind == "dense" else 1.0
            score = score + weight * train_cosine(bins, soft, cfg, soft_sigma_ms, soft_floor, aim_ms)
            score = score - count_penalty * (onsets.sum(-1) - bins.sum(-1)).abs()
        if rebound_penalty:
            score = score - rebound_penalty * rebounds(onsets, rebound_ms)
        if height_penalty:
            score = score - height_penalty * (phi - height_free).clamp_min(0).mean(-1)
        if strict_weight:
            score = score + strict_weight * window_strict_cosine(bins, onsets, cfg.bin_ms)
        return score

    def critic(x: Tensor, y: Tensor) -> Tensor:
        n, b, k = y.shape
        xs = x.unsqueeze(0).expand(n, b, x.shape[-1]).reshape(n * b, -1)
        phi0, omega0 = xs[:, 0] * cfg.phi_max, xs[:, 1] * cfg.command_scale
        u = commands_to_ms(y.reshape(n * b, k), cfg)
        u = torch.cat([u, u.new_zeros(n * b, continuation_ms)], -1)
        bins = xs[:, 2 : 2 + cfg.n_bins + continuation_ms // cfg.bin_ms]
        if plant_spread is not None:
            if b % plant_spread.groups:
                raise ValueError(f"batch size {b} is not a multiple of the plant groups "
                                 f"({plant_spread.groups}); change one of them")
            state = StickState(phi0, omega0, torch.zeros(n * b, 0))
            score = score_trace(bins, *_simulate_groups(state, u, cfg, plant_spread.draw(cfg.plant, x), n))
        else:
            plants = corners.with_nominal(cfg.plant) if corners is not None else [cfg.plant]
            traces = [simulate(StickState(phi0, omega0, torch.zeros(n * b, p.delay_ms)), u, cfg, p)
                      for p in plants]  # every window on every plant; the mean of the scores
            score = torch.stack([score_trace(bins, t.phi, t.omega, t.loudness) for t in traces]).mean(0)
        return score.view(n, b)

    critic.__qualname__ = f"drum_critic[{kind}]"
    return critic


def window_strict_cosine(bins: Tensor, onsets: Tensor, bin_ms: int) -> Tensor:
    """The evaluation metric on windows: ``onsets: [R, T]`` (0/1 per ms, ``T = bins * bin_ms``)
    counted into ``bin_ms`` bins, cosine against ``bins: [R, T / bin_ms]`` (0/1) -> ``[R]``;
    1 when both are empty, 0 when exactly one is (as :func:`strict_cosine`)."""
    r, t = onsets.shape
    if t != bins.shape[-1] * bin_ms:
        raise ValueError(f"onsets cover {t} ms, the bins {bins.shape[-1]} x {bin_ms} ms")
    return _cos(bins.to(onsets.dtype), onsets.view(r, -1, bin_ms).sum(-1))


def rebounds(onsets: Tensor, within_ms: int) -> Tensor:
    """``onsets: [R, T]`` (0/1 per ms) -> ``[R]``: how many onsets follow another onset of
    the same row by at most ``within_ms`` ms."""
    if within_ms < 1:
        raise ValueError(f"rebound_ms must be >= 1, got {within_ms}")
    c = torch.nn.functional.pad(onsets.cumsum(-1), (within_ms + 1, 0))  # c[:, t + w + 1] = onsets in [0, t]
    t = onsets.shape[-1]
    before = c[:, within_ms:within_ms + t] - c[:, :t]  # onsets in [t - w, t - 1]
    return (onsets * (before > 0).to(onsets.dtype)).sum(-1)


def _bin_counts(times_ms: Sequence[float] | np.ndarray, n_bins: int, bin_ms: int) -> np.ndarray:
    idx = np.floor(np.asarray(times_ms, dtype=np.float64) / bin_ms).astype(np.int64)
    idx = idx[(idx >= 0) & (idx < n_bins)]
    return np.bincount(idx, minlength=n_bins).astype(np.float64)


def strict_cosine(target_ms: Sequence[float] | np.ndarray, produced_ms: Sequence[float] | np.ndarray,
                  duration_ms: float, bin_ms: int = 10) -> float:
    """The paper's metric over a whole performance: target bins (0/1) against produced
    onset counts per ``bin_ms`` bin; 1.0 when both are empty, 0.0 when exactly one is."""
    n_bins = max(1, int(np.ceil(duration_ms / bin_ms)))
    t = np.minimum(_bin_counts(target_ms, n_bins, bin_ms), 1.0)
    p = _bin_counts(produced_ms, n_bins, bin_ms)
    nt, np_ = float(np.linalg.norm(t)), float(np.linalg.norm(p))
    if nt == 0 and np_ == 0:
        return 1.0
    if nt == 0 or np_ == 0:
        return 0.0
    return min(1.0, float(t @ p / (nt * np_)))


def onset_breakdown(target_ms: Sequence[float] | np.ndarray, produced_ms: Sequence[float] | np.ndarray,
                    duration_ms: float, bin_ms: int = 10) -> dict[str, Any]:
    """Where a performance gains and loses strict cosine, bin by bin (the bins of
    :func:`strict_cosine`): ``hit`` / ``missed`` target bins (with / without an onset),
    ``extra`` onsets beyond the first in a target bin, ``stray`` onsets in bins without a
    target, of which ``early`` / ``late`` lie in the bin just before / after a missed
    target bin (a timing near miss), and ``phase``: produced onsets counted by their ms
    within their bin (``bin_ms`` counts, ``floor(t) mod bin_ms``)."""
    n_bins = max(1, int(np.ceil(duration_ms / bin_ms)))
    t = np.minimum(_bin_counts(target_ms, n_bins, bin_ms), 1.0).astype(bool)
    p = _bin_counts(produced_ms, n_bins, bin_ms).astype(np.int64)
    missed = t & (p == 0)
    before = np.zeros(n_bins, dtype=bool)
    before[:-1] = missed[1:]
    after = np.zeros(n_bins, dtype=bool)
    after[1:] = missed[:-1]
    stray = ~t & (p > 0)
    early = stray & before
    late = stray & after & ~before
    phase = np.floor(np.asarray(produced_ms, dtype=np.float64)).astype(np.int64) % bin_ms
    return {"targets": int(t.sum()), "produced": int(p.sum()), "hit": int((t & (p > 0)).sum()),
            "missed": int(missed.sum()), "extra": int(np.clip(p - 1, 0, None)[t].sum()),
            "stray": int(p[stray].sum()), "early": int(p[early].sum()), "late": int(p[late].sum()),
            "phase": np.bincount(phase, minlength=bin_ms).tolist()}


def merge_breakdowns(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Sum of several :func:`onset_breakdown` results (e.g. over a set of rhythms)."""
    if not parts:
        raise ValueError("merge_breakdowns needs at least one breakdown")
    return {key: (np.sum([p[key] for p in parts], axis=0).tolist() if key == "phase"
                  else int(sum(p[key] for p in parts))) for key in parts[0]}


def timing_error_ms(target_ms: Sequence[float] | np.ndarray, produced_ms: Sequence[float] | np.ndarray,
                    tolerance_ms: float = 10.0) -> tuple[float, int]:
    """Mean absolute timing error (ms) of matched onsets and their number: targets in time
    order, each matched to the nearest unused produced onset within ``tolerance_ms``.
    ``(nan, 0)`` when nothing matches."""
    produced = sorted(float(p) for p in produced_ms)
    used = [False] * len(produced)
    errors: list[float] = []
    for tau in sorted(float(t) for t in target_ms):
        i = int(np.searchsorted(produced, tau - tolerance_ms))
        best, best_err = -1, tolerance_ms
        while i < len(produced) and produced[i] <= tau + tolerance_ms:
            if not used[i] and abs(produced[i] - tau) <= best_err:
                best, best_err = i, abs(produced[i] - tau)
            i += 1
        if best >= 0:
            used[best] = True
            errors.append(best_err)
    return (float(np.mean(errors)) if errors else float("nan")), len(errors)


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


class ConvPolicy(nn.Module):
    """Time-convolutional policy: the 30 target bins as a sequence, beside the state
    (``phi``, ``omega``, and both times a decay over the bins); same-padded convolutions of
    ``kernel`` bins (``channels`` wide) give ``bin_ms / hold_ms`` commands per bin, of which
    the first 40 are kept: ``x: [B, 32] -> [B, 40]``, ``headroom * command_scale * tanh``
    bounded (``headroom > 1``: past the plant's limit, which clips; see :func:`make_network`).
    Weights are shared over time, so "strike so many ms before a target" is learnt once.

    ``precision="bfloat16"`` runs the convolutions in bfloat16 (float32 weights, optimiser
    and everything after the last layer): its forward and backward took 1.2-1.7x less
    time on our CPU with bfloat16 matrix units; on others it can be slower.

    Only the positions the kept commands depend on are computed (the last layers need
    fewer of the 30 bins than the first): the same function as running every same-padded
    convolution over all 30 bins and cropping at the end, at about 3/4 of the cost."""

    def __init__(self, cfg: DrumConfig, channels: Sequence[int] = (48, 48), kernel: int = 9,
                 precision: Precision = "float32", headroom: float = 1.0) -> None:
        super().__init__()
        if headroom < 1.0:
            raise ValueError(f"headroom must be >= 1 (outputs reach the plant's limit), got {headroom}")
        if kernel % 2 != 1:
            raise ValueError(f"kernel must be odd (same padding), got {kernel}")
        if precision not in ("float32", "bfloat16"):
            raise ValueError(f"precision must be float32|bfloat16, got {precision!r}")
        self.cfg, self.precision, self.scale = cfg, precision, headroom * cfg.command_scale
        layers: list[nn.Module] = []
        width = 5
        for c in channels:
            layers += [nn.Conv1d(width, c, kernel, padding=kernel // 2), nn.ReLU()]
            width = c
        self.per_bin = cfg.bin_ms // cfg.hold_ms
        layers.append(nn.Conv1d(width, self.per_bin, 1))
        self.body = nn.Sequential(*layers)
        n = cfg.n_bins + cfg.n_lookahead_bins
        self.register_buffer("decay", torch.exp(-torch.arange(n, dtype=torch.float32) / 4.0))
        self.needs = self._needed_positions(-(-cfg.n_commands // self.per_bin))

    def _needed_positions(self, n_out: int) -> list[int]:
        """Per layer of ``body``, how many leading output positions are needed so that the
        last layer's first ``n_out`` are exact (a same-padded kernel of half-width h needs
        h more positions of its input than of its output)."""
        needs: list[int] = []
        need = n_out
        for layer in reversed(self.body):
            needs.append(need)
            if isinstance(layer, nn.Conv1d):
                need += layer.kernel_size[0] // 2
        return needs[::-1]

    def forward(self, x: Tensor) -> Tensor:
        bins = x[..., 2:]  # [B, 30]
        phi, omega = x[..., :1].expand_as(bins), x[..., 1:2].expand_as(bins)
        decay = cast(Tensor, self.decay).expand_as(bins)
        h = torch.stack([bins, phi, omega, phi * decay, omega * decay], dim=-2)  # [B, 5, 30]
        with torch.autocast(h.device.type, dtype=torch.bfloat16, enabled=self.precision == "bfloat16"):
            for layer, need in zip(self.body, self.needs, strict=True):
                if isinstance(layer, nn.Conv1d):  # same padding on the left, crop on the right
                    half = layer.kernel_size[0] // 2
                    h = h[..., : need + half]
                    h = F.pad(h, (half, need + half - h.shape[-1]))
                    h = F.conv1d(h, layer.weight, layer.bias)  # [B, C, need]
                else:
                    h = layer(h)
        out = h.float().transpose(-1, -2).flatten(-2)[..., : self.cfg.n_commands]  # [B, 40]
        return self.scale * torch.tanh(out)


def make_network(cfg: DrumConfig, hidden: Sequence[int] = (256, 256), kind: str = "mlp",
                 kernel: int = 9, precision: Precision = "float32", headroom: float = 1.0) -> nn.Module:
    """``kind="mlp"``: ``32 -> ReLU MLP -> 40``, then ``headroom * command_scale * tanh``
    (commands in rad/s); ``kind="conv"``: :class:`ConvPolicy` with ``hidden`` channels,
    ``kernel`` bins wide, convolutions in ``precision``.

    ``headroom = 1`` (default) bounds the outputs exactly at the plant's nominal limit.
    With ``headroom > 1`` the plant's clipping does the last part of the bounding, so a
    full-speed command is no longer a saturated ``tanh`` (Eq. 1-3 then still move it)."""
    if kind == "conv":
        return ConvPolicy(cfg, hidden, kernel, precision, headroom)  # checks headroom itself
    if headroom < 1.0:
        raise ValueError(f"headroom must be >= 1 (outputs reach the plant's limit), got {headroom}")
    return nn.Sequential(*mlp(cfg.n_inputs, hidden, cfg.n_commands), nn.Tanh(),
                         Affine(headroom * cfg.command_scale))
