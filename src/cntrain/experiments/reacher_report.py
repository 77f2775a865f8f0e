"""The reacher experiment's report: results.json, table.md and two plots.

``results.json`` keys: ``rows`` (every method on the same episodes: mean, std, min, max, episodes),
``chosen`` (the CNT inference row), ``train_wall_s`` (training wall time per method; ``planner``: the
time of its evaluation episodes, it has no training), ``cpu_s`` (the process's CPU seconds over the
same spans), ``gap_to_planner`` ((row mean - planner mean) /
|planner mean|: 0 at the ceiling, -0.05 five per cent below it), ``goals`` (the issue's three checks
on the chosen network), ``curves`` (each method's mean simulated validation return against its
training wall time), ``config``, ``machine``, ``wall_s``.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import __version__
from ..core.checkpoint import atomic_write_text
from .common import machine, plot_curves, write_json

if TYPE_CHECKING:
    from .reacher import ReacherConfig

__all__ = ["LABELS", "summarize", "write_report"]

LABELS = {
    "theta1": "theta_1 (CNT)",
    "theta2": "theta_2 (CNT)",
    "theta3": "theta_3 (CNT)",
    "ensemble_average": "average of the CNT networks' controls",
    "sac": "SAC (SB3)",
    "td3": "TD3 (SB3)",
    "planner": "planner (true-model CEM, same critic and protocol: the ceiling)",
}


def summarize(returns: np.ndarray) -> dict[str, float]:
    """Mean, std, min, max and count of episode returns ``[E]``."""
    return {"mean": float(returns.mean()), "std": float(returns.std()), "min": float(returns.min()),
            "max": float(returns.max()), "episodes": int(len(returns))}


def _goals(rows: dict[str, dict[str, float]], wall: dict[str, float], cpu: dict[str, float],
           chosen: str | None) -> dict[str, bool | None]:
    """The issue's checks on the chosen CNT row (None where a row is missing)."""
    c, sac, plan = rows.get(chosen or ""), rows.get("sac"), rows.get("planner")
    return {
        "cnt_mean_ge_sac": None if c is None or sac is None else c["mean"] >= sac["mean"],
        "cnt_wall_le_sac": None if "cnt" not in wall or "sac" not in wall else wall["cnt"] <= wall["sac"],
        "cnt_cpu_le_sac": None if "cnt" not in cpu or "sac" not in cpu else cpu["cnt"] <= cpu["sac"],
        "cnt_within_5pct_of_planner": None if c is None or plan is None
        else c["mean"] >= plan["mean"] - 0.05 * abs(plan["mean"]),
    }


def write_report(cfg: ReacherConfig, returns: dict[str, np.ndarray], wall: dict[str, float],
                 cpu: dict[str, float], curves: dict[str, tuple[list[float], list[float]]],
                 chosen_index: int | None, planner_s: float | None, t0: float) -> dict[str, Any]:
    """Write table.md, curves.png, returns_hist.png and results.json; returns results.json's content."""
    rows = {k: summarize(r) for k, r in returns.items()}
    chosen = None
    if chosen_index is not None:
        chosen = "ensemble_average" if cfg.selection == "ensemble" else f"theta{chosen_index + 1}"
    plan = rows.get("planner")
    gaps = {k: (r["mean"] - plan["mean"]) / abs(plan["mean"]) for k, r in rows.items()} if plan else {}
    train_wall = dict(wall)
    if planner_s is not None:
        train_wall["planner"] = planner_s
    goals = _goals(rows, wall, cpu, chosen)
    results: dict[str, Any] = {
        "experiment": "reacher", "budget": cfg.budget, "metric": "episode return in gymnasium Reacher-v5",
        "unit": "return (50 steps)", "rows": rows, "chosen": chosen, "train_wall_s": train_wall, "cpu_s": cpu,
        "gap_to_planner": gaps, "goals": goals,
        "eval_seeds": [cfg.eval_seed, cfg.eval_seed + cfg.episodes - 1],
        "curves": curves, "wall_s": time.perf_counter() - t0, "config": cfg, "cntrain_version": __version__,
        "machine": machine(),
    }
    lines = ["# Reacher-v5 (beyond the paper: the pendulum's protocol on MuJoCo)", "",
             f"{cfg.episodes} episodes from `reset(seed={cfg.eval_seed} + e)`, the same for every method; "
             f"CNT and planner: {cfg.horizon} controls planned, {cfg.apply} applied, re-planned; SAC / TD3: "
             "one control per step.", "",
             "| method | mean | std | min | max | gap to planner | training wall s | CPU s |",
             "|---|---|---|---|---|---|---|---|"]
    for key, r in rows.items():
        mark = " **(chosen)**" if key == chosen else ""
        gap = f"{gaps[key]:+.1%}" if key in gaps else "—"
        method = "cnt" if key.startswith("theta") or key == "ensemble_average" else key
        w, c = train_wall.get(method), cpu.get(method)
        lines.append(f"| {LABELS.get(key, key)}{mark} | {r['mean']:.3f} | {r['std']:.3f} | {r['min']:.3f} | "
                     f"{r['max']:.3f} | {gap} | {'—' if w is None else f'{w:.0f}'} | "
                     f"{'—' if c is None else f'{c:.0f}'} |")
    lines += ["", f"- budget `{cfg.budget}`; CNT: {cfg.max_steps} steps of {cfg.batch_size} states, "
              f"{cfg.n_networks} networks, explore_sigma {cfg.explore_sigma} x {cfg.explore_samples}; "
              f"SAC / TD3: {cfg.sb3_steps} env steps (learning_starts {cfg.sb3_learning_starts}); planner: "
              f"CEM {cfg.planner_population} x {cfg.planner_iterations} iterations, warm-started"
              + (f", its {cfg.episodes} episodes took {planner_s:.0f} s" if planner_s is not None else "")
              + ".",
              "- training wall s: CNT's fit (validation included); SAC / TD3: learn() without the learning "
              "curve's evaluations; planner: its evaluation episodes (it has no training); CPU s: this "
              "process's CPU time over the same span (curve evaluations included), the fairer figure on a "
              "shared machine; CNT's three rows share one training run.",
              "- goals (chosen network): " + ", ".join(f"{k}: {v}" for k, v in goals.items()) + "."]
    atomic_write_text(cfg.out / "table.md", "\n".join(lines) + "\n")
    _plots(cfg, returns, curves, plan["mean"] if plan else None)
    write_json(cfg.out / "results.json", results)
    return results


def _plots(cfg: ReacherConfig, returns: dict[str, np.ndarray],
           curves: dict[str, tuple[list[float], list[float]]], planner_mean: float | None) -> None:
    """curves.png (validation return against training wall time) and returns_hist.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if curves:
        refs = {"planner (evaluation episodes)": planner_mean} if planner_mean is not None else None
        plot_curves(cfg.out / "curves.png", curves, "training wall time (s)",
                    "mean return, simulated validation episodes", "Reacher-v5: learning curves", refs)
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    lo = min(float(r.min()) for r in returns.values())
    hi = max(float(r.max()) for r in returns.values())
    bins = [float(b) for b in np.linspace(lo, hi, 40)]
    for name, r in returns.items():
        ax.hist(r, bins=bins, histtype="step", lw=1.3, label=f"{name} (mean {r.mean():.2f})")
    ax.set_xlabel("episode return")
    ax.set_ylabel("episodes")
    ax.set_title(f"Reacher-v5: returns of the {cfg.episodes} evaluation episodes")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(cfg.out / "returns_hist.png")
    plt.close(fig)
