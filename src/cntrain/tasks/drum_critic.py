"""The drum task's training critic (ours: the paper's strict metric gives ranking no signal).

The evaluation metric (:func:`cntrain.tasks.drum_metrics.strict_cosine`) is 0 for every
network that does not strike inside a target's 10 ms bin yet, so three fresh networks tie
on nearly every window and Eq. 1-3 have nothing to rank.  The critic here plays every
window on the plant and scores what it produced with smoothed cosines and a soft strike
train (:func:`make_critic`); beyond the paper it can also prefer strokes that keep their
timing on a mismatched plant (:class:`PlantCorners`, ``aim_ms``, the rebound and height
penalties of the README's recommended recipe).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from .drum_plant import DrumConfig, PlantParams, StickState, commands_to_ms, simulate

__all__ = ["train_cosine", "PlantCorners", "make_critic", "rebounds", "WIDE_SIGMA_MS", "SOFT_HEIGHT",
           "SOFT_SIGMA_MS", "SOFT_FLOOR", "SOFT_WEIGHT", "WIDE_WEIGHT", "COUNT_PENALTY",
           "CONTINUATION_MS", "REBOUND_MS", "HEIGHT_FREE"]

WIDE_SIGMA_MS = 20.0
"""Width (ms) of the bumps of the wide onset cosine."""
SOFT_HEIGHT = 0.1
"""Height scale (rad) of the soft strike train ``relu(-omega) / command_scale * exp(-phi / h)``."""
SOFT_SIGMA_MS = 3.0
"""Width (ms) of the bumps of the soft strike train's cosine."""
SOFT_FLOOR = 0.5
"""Amplitude floor of the soft strike train's cosine (see :func:`train_cosine`)."""
SOFT_WEIGHT = 0.5
"""Weight of the soft strike train's cosine."""
WIDE_WEIGHT = 1.0
"""Weight of the wide onset cosine."""
COUNT_PENALTY = 0.25
"""Score lost per onset more or fewer than the window's targets."""
CONTINUATION_MS = 50
"""The critic also scores this stretch of the next window, played with u = 0."""
REBOUND_MS = 20
"""An onset within this many ms after another counts as a sounding rebound (``rebound_penalty``)."""
HEIGHT_FREE = 0.2
"""Height (rad) up to which ``height_penalty`` costs nothing."""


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
class PlantCorners:
    """Robust critic (beyond the paper): every window is also played on the two corners of
    a mismatch box that bound a stroke's timing, and its score is the mean over the nominal
    plant and both corners.

    ``slow``: ``tau_s x (1 + spread)``, ``restitution x (1 - spread)``, ``u_max x (1 - spread)``
    and a ``delay_ms`` actuation delay (the motor slower, weaker and late); ``fast``: the
    opposite factors and no delay.  Every window meets all three plants, so a stroke that
    only works on the nominal plant loses on every window."""

    spread: float = 0.2
    """Relative half-width of the box on tau, restitution and the command limit (the spec's "up to 20%")."""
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
        """``[nominal, slow, fast]``: the plants the critic averages over."""
        return [nominal, *self.plants(nominal)]

    def describe(self) -> str:
        return (f"mean over nominal, slow (tau x{1 + self.spread:g}, restitution and limit "
                f"x{1 - self.spread:g}, delay {self.delay_ms} ms) and fast corner")


def make_critic(cfg: DrumConfig, aim_ms: float = 0.0, rebound_penalty: float = 0.0,
                height_penalty: float = 0.0, corners: PlantCorners | None = None,
                ) -> Callable[[Tensor, Tensor], Tensor]:
    """Training critic ``critic(x: [B, 32], y: [N, B, 40]) -> [N, B]`` (higher is better).

    Each of the N * B command windows is played on the nominal plant from the state in x
    (and ``CONTINUATION_MS`` further with ``u = 0``, scored against the look-ahead bins, so a
    stroke left heading for the head, or a strike due early in the next window that was not
    prepared, costs here); what it produced is scored against the window's target bins by
    the sum of

    * the smoothed cosine of the onset train (bumps of ``cfg.sigma_ms``), which alone ties
      all networks that do not strike yet (score 0), and all silent ones on empty windows;
    * ``WIDE_WEIGHT`` x the same with bumps of ``WIDE_SIGMA_MS``;
    * ``SOFT_WEIGHT`` x the cosine of a *soft strike train*
      ``relu(-omega) / command_scale * exp(-phi / SOFT_HEIGHT)`` (downward speed near the
      head; non-zero before any onset), bumps of ``SOFT_SIGMA_MS``, with the amplitude
      floor ``SOFT_FLOOR`` (:func:`train_cosine`) so hovering slowly near the head at the
      right time does not score like a strike;
    * ``-COUNT_PENALTY`` per onset more or fewer than the targets (bounces and double strikes
      hardly change a smoothed cosine).

    Beyond the paper (the README's recommended recipe): ``rebound_penalty`` per onset that
    follows another within ``REBOUND_MS`` (:func:`rebounds`: a sounding rebound; unlike the
    count penalty, a missed target elsewhere does not cancel it); ``height_penalty`` per
    radian of the stick's mean height above ``HEIGHT_FREE`` over the window (short strokes,
    whose timing depends less on the plant); ``aim_ms`` moves the target bumps from the
    centre of each 10 ms bin (negative: earlier, so a plant that strikes late leaves them
    inside); with ``corners`` the score is the mean over the nominal and the two corner
    plants (:class:`PlantCorners`).
    """
    if not abs(aim_ms) < cfg.bin_ms / 2:
        raise ValueError(f"aim_ms must lie inside the bin: |aim_ms| < {cfg.bin_ms / 2}, got {aim_ms!r}")
    if rebound_penalty < 0 or height_penalty < 0:
        raise ValueError(f"rebound_penalty and height_penalty must be >= 0, got {rebound_penalty!r}, "
                         f"{height_penalty!r}")

    def score_trace(bins: Tensor, phi: Tensor, omega: Tensor, loud: Tensor) -> Tensor:
        """``bins: [R, bins]`` against one played trace (``[R, T]`` each) -> ``[R]``."""
        score = torch.zeros(bins.shape[0])
        onsets = (loud > 0).to(phi.dtype)
        score = score + train_cosine(bins, onsets, cfg, cfg.sigma_ms, aim_ms=aim_ms)
        score = score + WIDE_WEIGHT * train_cosine(bins, onsets, cfg, WIDE_SIGMA_MS, aim_ms=aim_ms)
        soft = (-omega).clamp_min(0) / cfg.command_scale * torch.exp(-phi / SOFT_HEIGHT)
        score = score + SOFT_WEIGHT * train_cosine(bins, soft, cfg, SOFT_SIGMA_MS, SOFT_FLOOR, aim_ms)
        score = score - COUNT_PENALTY * (onsets.sum(-1) - bins.sum(-1)).abs()
        if rebound_penalty:
            score = score - rebound_penalty * rebounds(onsets, REBOUND_MS)
        if height_penalty:
            score = score - height_penalty * (phi - HEIGHT_FREE).clamp_min(0).mean(-1)
        return score

    plants = corners.with_nominal(cfg.plant) if corners is not None else [cfg.plant]

    def critic(x: Tensor, y: Tensor) -> Tensor:
        n, b, k = y.shape
        xs = x.unsqueeze(0).expand(n, b, x.shape[-1]).reshape(n * b, -1)
        phi0, omega0 = xs[:, 0] * cfg.phi_max, xs[:, 1] * cfg.command_scale
        u = commands_to_ms(y.reshape(n * b, k), cfg)
        u = torch.cat([u, u.new_zeros(n * b, CONTINUATION_MS)], -1)
        bins = xs[:, 2 : 2 + cfg.n_bins + CONTINUATION_MS // cfg.bin_ms]
        traces = [simulate(StickState(phi0, omega0, torch.zeros(n * b, p.delay_ms)), u, cfg, p)
                  for p in plants]  # every window on every plant; the mean of the scores
        score = torch.stack([score_trace(bins, t.phi, t.omega, t.loudness) for t in traces]).mean(0)
        return score.view(n, b)

    critic.__qualname__ = "drum_critic"
    return critic


def rebounds(onsets: Tensor, within_ms: int) -> Tensor:
    """``onsets: [R, T]`` (0/1 per ms) -> ``[R]``: how many onsets follow another onset of
    the same row by at most ``within_ms`` ms."""
    if within_ms < 1:
        raise ValueError(f"rebound_ms must be >= 1, got {within_ms}")
    c = torch.nn.functional.pad(onsets.cumsum(-1), (within_ms + 1, 0))  # c[:, t + w + 1] = onsets in [0, t]
    t = onsets.shape[-1]
    before = c[:, within_ms:within_ms + t] - c[:, :t]  # onsets in [t - w, t - 1]
    return (onsets * (before > 0).to(onsets.dtype)).sum(-1)
