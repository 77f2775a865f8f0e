"""The pendulum experiment's report: results.json, table.md (paper Tables 4-5) and the plots.

``results.json`` keys: ``rows`` / ``rows_100`` (every method over all / the first 100 episodes:
mean, std, geomean, episodes, best 100-episode window), ``chosen`` (the inference row),
``paper`` (Tables 4 and 5), ``gap_to_planner_100`` (each CNT row against ``planner25`` on the
same first <= 100 episodes), ``train_wall_s``, ``wall_s``, ``config``, ``machine``, ``curves``
(CNT: each network's simulated validation return; oracle: its mean 25-step validation critic)
and ``selection`` (the evaluation steps, returns and where each network was kept).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .. import __version__
from ..core.checkpoint import atomic_write_text
from ..tasks import pendulum as task
from .common import machine, plot_curves, write_json

if TYPE_CHECKING:
    from .pendulum import PendulumConfig

__all__ = ["LABELS", "table", "write_report"]

LABELS = {
    "theta1": "theta_1 (CNT, 25 planned / 5 applied)",
    "theta2": "theta_2 (CNT)",
    "theta3": "theta_3 (CNT)",
    "ensemble_average": "average of the CNT networks' torques (selection=ensemble)",
    "ddpg": "DDPG (SB3, zoo)",
    "td3": "TD3 (SB3, zoo)",
    "sac": "SAC (SB3, zoo)",
    "oracle": "gradient oracle (same net, backprop through dynamics)",
    "planner25": "planner25 (true-model CEM, 25/5: the design's ceiling)",
    "dp": "DP optimum (grid)",
    **{f"theta{i}_rollout": f"theta_{i} inside the rollout algorithm (beyond paper; true model at test time)"
       for i in (1, 2, 3)},
}


def table(title: str, rows: dict[str, dict[str, Any]], paper: dict[str, dict[str, float]],
          notes: list[str], chosen: str | None) -> str:
    """One markdown table: our rows beside the paper's mean / std / geomean."""
    lines = [
        f"## {title}",
        "",
        "| method | episodes | mean | std | geomean | best 100-ep window | "
        "paper mean | paper std | paper geomean |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def f(x: float | None) -> str:
        return "—" if x is None else f"{x:.2f}"

    for key, r in rows.items():
        p = paper.get(key, {})
        mark = " **(chosen)**" if key == chosen else ""
        lines.append(
            f"| {LABELS.get(key, key)}{mark} | {r['episodes']} | {f(r['mean'])} | {f(r['std'])} | "
            f"{f(r['geomean'])} | {f(r.get('best_window_mean'))} | {f(p.get('mean'))} | "
            f"{f(p.get('std'))} | {f(p.get('geomean'))} |"
        )
    return "\n".join(lines + [""] + [f"- {n}" for n in notes]) + "\n"


def _chosen(cfg: PendulumConfig, trained: dict[str, Any]) -> str | None:
    if "cnt" not in trained:
        return None
    return "ensemble_average" if cfg.selection == "ensemble" else f"theta{trained['cnt'].chosen + 1}"


def write_report(cfg: PendulumConfig, trained: dict[str, Any], returns: dict[str, np.ndarray],
                 t0: float) -> dict[str, Any]:
    """Write table.md, the plots and results.json into ``cfg.out``; returns results.json's content."""
    rows = {k: task.summarize(r) for k, r in returns.items()}
    rows_100 = {k: task.summarize(r[:100]) for k, r in returns.items()}
    chosen = _chosen(cfg, trained)
    ceiling = returns.get(f"planner{cfg.horizon}")
    n_gap = min(100, len(ceiling)) if ceiling is not None else 0
    gaps = {
        k: float(r[:n_gap].mean() / ceiling[:n_gap].mean() - 1)  # type: ignore[index]
        for k, r in returns.items()
        if n_gap and (k.startswith("theta") or k == "ensemble_average")
    }
    n_max = max(cfg.episodes)
    results: dict[str, Any] = {
        "experiment": "pendulum",
        "budget": cfg.budget,
        "metric": "episode return in gymnasium Pendulum-v1",
        "unit": "return (200 steps)",
        "rows": rows,
        "rows_100": rows_100,
        "chosen": chosen,
        "paper": {"table4_best100": task.PAPER_100, "table5_10000": task.PAPER_10K},
        "gap_to_planner_100": gaps,
        "train_wall_s": trained["wall_s"],
        "wall_s": time.perf_counter() - t0,
        "config": cfg,
        "cntrain_version": __version__,
        "machine": machine(),
        "eval_seeds": [cfg.eval_seed, cfg.eval_seed + n_max - 1],
        "curves": trained["curves"],
        "selection": trained["selection"],
    }
    notes = [
        f"budget `{cfg.budget}`"
        + (f", recipe `{cfg.recipe}` (beyond the paper)" if cfg.recipe != "paper" else "")
        + f"; episodes start at `reset(seed={cfg.eval_seed} + e)`; chosen network "
        f"(selection={cfg.selection}, by simulated validation episodes): {chosen}; training wall s: "
        + ", ".join(f"{k} {v:.0f}" for k, v in trained["wall_s"].items()),
        "geomean = -exp(mean(log(-return))); the paper's Table 4 is its *best* 100-episode window, "
        "shown beside our first 100 episodes; our best window over the long run is its own column.",
        "paper rows: Pendulum-v0 (velocity clipped after the angle update); ours: Pendulum-v1.",
    ]
    if gaps:
        notes.append(
            f"mean over the first {n_gap} episodes relative to planner{cfg.horizon} on the same episodes: "
            + ", ".join(f"{k} {v:+.1%}" for k, v in gaps.items())
        )
    text = "# Inverted pendulum (paper Section 4.3)\n\n" + table(
        "First 100 episodes (paper Table 4)", rows_100, task.PAPER_100, notes, chosen)
    if n_max > 100:
        text += "\n" + table(f"{n_max} episodes (paper Table 5)", rows, task.PAPER_10K, [], chosen)
    _plots(cfg, trained, returns, chosen)
    atomic_write_text(cfg.out / "table.md", text)
    write_json(cfg.out / "results.json", results)
    return results


def _plots(cfg: PendulumConfig, trained: dict[str, Any], returns: dict[str, np.ndarray], chosen: str | None
           ) -> None:
    """curves.png (CNT's validation returns), returns_hist.png, theta_t.png (the chosen network)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cnt_curves = {k: v for k, v in trained["curves"].items() if k.startswith("theta")}
    if cnt_curves:
        plot_curves(cfg.out / "curves.png", cnt_curves, "samples seen",
                    "mean return, simulated validation episodes", "Pendulum: CNT training curves")
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    lo = min(float(r.min()) for r in returns.values())
    bins = [float(b) for b in np.linspace(lo, 0, 60)]
    for name, r in returns.items():
        ax.hist(r, bins=bins, histtype="step", lw=1.3, label=f"{name} ({len(r)})", density=True)
    ax.set_xlabel("episode return")
    ax.set_ylabel("density")
    ax.set_title("Pendulum-v1: distribution of episode returns")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(cfg.out / "returns_hist.png")
    plt.close(fig)
    if chosen is None:
        return
    rets, th = task.run_episodes(task.network_planner(trained["cnt"].network),
                                 range(cfg.eval_seed, cfg.eval_seed + 4), apply=cfg.apply, record_theta=True)
    assert th is not None
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    t = np.arange(th.shape[1]) * task.PendulumDynamics().dt
    for e in range(th.shape[0]):
        ax.plot(t, np.asarray(task.angle_normalize(torch.as_tensor(th[e]))),
                label=f"seed {cfg.eval_seed + e}: return {rets[e]:.1f}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("theta (rad, 0 = upright)")
    ax.set_title(f"{chosen}: theta(t), {cfg.horizon} planned / {cfg.apply} applied")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(cfg.out / "theta_t.png")
    plt.close(fig)
