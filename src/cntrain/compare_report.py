"""Results of ``cntrain compare``: rows over seeds, CNT's evaluations to reach the best peer,
``results.json``, ``table.md`` and the two plots (docs/compare.md, "Output")."""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .compare_core import MethodRun

__all__ = ["aggregate", "as_score", "evals_to_reach", "mean_curve", "plot", "results", "seed_row",
           "std_over_seeds", "table", "write_folder"]

Curve = list[tuple[int, float, float]]


def mean_curve(curves: Sequence[Curve]) -> list[tuple[float, float, float, float, float]]:
    """Pointwise over seeds (the measurement points are the same for every seed of a method):
    ``(evals, mean wall_s, mean, min, max)``."""
    n = min(len(c) for c in curves)
    out = []
    for i in range(n):
        vals = [c[i][2] for c in curves]
        out.append((statistics.fmean(c[i][0] for c in curves), statistics.fmean(c[i][1] for c in curves),
                    statistics.fmean(vals), min(vals), max(vals)))
    return out


def std_over_seeds(values: Sequence[float]) -> float:
    """The sample std over seeds: 0 for one seed, NaN where a value is not finite (a diverged run)."""
    if not all(math.isfinite(v) for v in values):
        return math.nan
    return statistics.stdev(values) if len(values) > 1 else 0.0


def seed_row(finals: Sequence[float], evals: Sequence[int], walls: Sequence[float], curves: Sequence[Curve],
             settings: Any, info: dict[str, float]) -> dict[str, Any]:
    """One method's row from its per-seed figures (what :func:`aggregate` and ``cntrain compare-merge``
    build): ``final`` (test error mean/std over seeds), ``evals``, ``wall_s`` (means), ``curve``
    ``[[evals, validation error]]`` (mean over seeds), the band, the best validation error (the
    reported network's), and per seed its wall seconds and its curve ``[[evals, wall_s, validation
    error]]`` (``seed_wall_s``, ``seed_curves``: what a merge of separate runs needs)."""
    curve = mean_curve(curves) if all(curves) else []
    return {
        "final": {"mean": statistics.fmean(finals), "std": std_over_seeds(finals)},
        "per_seed": list(finals),
        "evals": int(statistics.fmean(evals)),
        "wall_s": statistics.fmean(walls),
        "curve": [[c[0], c[2]] for c in curve],
        "curve_wall": [[c[1], c[2]] for c in curve],
        "band": [[c[0], c[3], c[4]] for c in curve],
        "best_val": statistics.fmean(min(p[2] for p in c) for c in curves) if curve else math.nan,
        "seed_wall_s": list(walls),
        "seed_curves": [[[e, w, v] for e, w, v in c] for c in curves],
        "settings": settings,
        "info": info,
    }


def aggregate(runs: Sequence[MethodRun], finals: Sequence[float], settings: Any) -> dict[str, Any]:
    """One method's row over its seeds' runs (:func:`seed_row`)."""
    return seed_row(finals, [r.evals for r in runs], [r.wall_s for r in runs], [r.curve for r in runs],
                    settings, {k: statistics.fmean(r.info[k] for r in runs) for k in runs[0].info})


def evals_to_reach(curve: Sequence[Sequence[float]], target: float) -> int | None:
    """First evaluation count at which a (lower-is-better) curve reaches ``target``; None if never."""
    for evals, value in curve:
        if value <= target:
            return int(evals)
    return None


def as_score(row: dict[str, Any]) -> dict[str, Any]:
    """A row of errors as a row of scores (minus every metric value; evaluations, seconds kept), and
    a row of scores as a row of errors: it is its own inverse."""
    out = dict(row)
    out["final"] = {"mean": -row["final"]["mean"], "std": row["final"]["std"]}
    out["per_seed"] = [-v for v in row["per_seed"]]
    out["curve"] = [[e, -v] for e, v in row["curve"]]
    out["curve_wall"] = [[w, -v] for w, v in row["curve_wall"]]
    out["band"] = [[e, -hi, -lo] for e, lo, hi in row["band"]]
    out["best_val"] = -row["best_val"]
    out["seed_curves"] = [[[e, w, -v] for e, w, v in c] for c in row.get("seed_curves", [])]
    return out


def results(task: str, budget: str, budget_evals: int, metric: str, rows: Mapping[str, dict[str, Any]],
            peers: Sequence[str], higher_is_better: bool = False, **extra: Any) -> dict[str, Any]:
    """The results.json object: rows plus ``best_peer`` (best test mean among ``peers``) and
    ``cnt_evals_to_best_peer`` (where CNT's mean validation curve first reaches that peer's best
    validation error; null if never, or without a cnt or peer row) and their ratio.

    ``rows`` hold errors (lower is better); with ``higher_is_better`` the metric is a score and
    every metric value is written as minus the error (the score itself)."""
    ran = [p for p in peers if p in rows]
    best = min(ran, key=lambda p: rows[p]["final"]["mean"]) if ran else None
    to_best = ratio = None
    if best is not None and "cnt" in rows:
        to_best = evals_to_reach(rows["cnt"]["curve"], rows[best]["best_val"])
        ratio = None if to_best is None else to_best / max(1, rows[best]["evals"])
    shown = {k: as_score(v) for k, v in rows.items()} if higher_is_better else dict(rows)
    return {"task": task, "budget": budget, "budget_evals": budget_evals, "metric": metric,
            "higher_is_better": higher_is_better, "rows": shown, "best_peer": best,
            "cnt_evals_to_best_peer": to_best, "cnt_evals_ratio_to_best_peer": ratio, **extra}


def _fmt(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else "—"


def table(res: Mapping[str, Any], command: str) -> str:
    """table.md: one line per method (test error over seeds, evaluations, wall seconds)."""
    rows = res["rows"]
    counts = sorted({len(r["per_seed"]) for r in rows.values()}) or [0]
    seeds = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]} (by row)"
    head = f"# compare {res['task']} ({res['budget']} budget: {res['budget_evals']:,} critic evaluations)"
    better = "higher" if res.get("higher_is_better") else "lower"
    lines = [head, "",
             f"Metric: {res['metric']} on the test set, {better} is better; "
             f"mean ± std over {seeds} seeds.", "",
             "| method | test metric | std | evaluations | wall s | best validation |",
             "|---|---|---|---|---|---|"]
    for name, r in rows.items():
        cost = f"{r['evals']:,}" + (" env steps" if "env_steps" in r.get("info", {}) else "")
        lines.append(f"| {name} | {_fmt(r['final']['mean'])} | {_fmt(r['final']['std'])} | {cost} | "
                     f"{r['wall_s']:.1f} | {_fmt(r['best_val'])} |")
    lines += ["", f"- best peer: {res['best_peer']}"]
    to = res["cnt_evals_to_best_peer"]
    if res["best_peer"] is not None and "cnt" in rows:
        lines.append("- CNT reached the best peer's validation error after "
                     + ("never (within the budget)" if to is None else
                        f"{to:,} evaluations ({res['cnt_evals_ratio_to_best_peer']:.3g} of the peer's)"))
    lines += [f"- command: `{command}`", ""]
    return "\n".join(lines)


def plot(path: Path, rows: Mapping[str, dict[str, Any]], x: str, title: str, ylabel: str) -> None:
    """Validation error against ``x`` ("evals" or "wall"), log y (linear where an error is <= 0),
    one line per method and a min..max band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    for name, r in rows.items():
        if not r["curve"]:  # no validation curve (the SB3 rows)
            continue
        xs = [p[0] for p in (r["curve"] if x == "evals" else r["curve_wall"])]
        ys = [p[1] for p in r["curve"]]
        (line,) = ax.plot(xs, ys, label=name, lw=1.4)
        ax.fill_between(xs, [b[1] for b in r["band"]], [b[2] for b in r["band"]], color=line.get_color(),
                        alpha=0.2, lw=0)
    values = [p[1] for r in rows.values() for p in r["curve"]]
    if values and min(values) > 0:  # log scale for errors; a score-based error can be <= 0
        ax.set_yscale("log")
    ax.set_xlabel("critic evaluations" if x == "evals" else "wall seconds (training, validation included)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=8)
    else:  # only rows without a validation curve (SB3)
        ax.text(0.5, 0.5, "no validation curves", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_folder(out: Path, res: Mapping[str, Any], title: str) -> None:
    """``results.json``, ``table.md`` (with ``res["command"]``) and the two plots of ``res`` (a
    :func:`results` object) into the folder ``out``."""
    from .core.checkpoint import atomic_write_text
    from .experiments.common import write_json

    write_json(out / "results.json", res)
    atomic_write_text(out / "table.md", table(res, str(res["command"])))
    hib = bool(res["higher_is_better"])
    rows = {k: as_score(dict(v)) for k, v in res["rows"].items()} if hib else res["rows"]  # errors again
    ylabel = f"validation {'minus ' if hib else ''}{res['metric']}"
    plot(out / "curves_evals.png", rows, "evals", title, ylabel)
    plot(out / "curves_wall.png", rows, "wall", title, ylabel)
