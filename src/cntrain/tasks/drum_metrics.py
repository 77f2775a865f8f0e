"""The drum task's evaluation metric (paper Section 4.4, Table 6) and its diagnostics.

The paper's metric is strict: produced onsets are counted into 10 ms bins over the whole
performance and compared by cosine with the 0/1 target bins, so an onset outside its
target's bin is wrong, however close (:func:`strict_cosine`; 1 when both are empty, 0 when
exactly one is).  :func:`onset_breakdown` and :func:`timing_error_ms` say where a
performance loses it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["strict_cosine", "onset_breakdown", "merge_breakdowns", "timing_error_ms"]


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
