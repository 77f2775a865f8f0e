"""Table and plots of the drum experiment (paper Section 4.4, Table 6)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..tasks.drum import PAPER, PlantCorners, Playback
from ..tasks.drum_critic import HEIGHT_FREE
from ..tasks.drum_material import Rhythm
from ..tasks.drum_plant import DrumConfig

__all__ = ["table", "plot_performance"]

LABELS = {"theta1": "theta_1 (CNT)", "theta2": "theta_2 (CNT)", "theta3": "theta_3 (CNT)",
          "ensemble": "ensemble (CNT, output average)",
          "scripted": "scripted stroke controller (model-based)", "phi": "phi (supervised)"}
PICK = {"random": "paper: one at random", "best": "beyond the paper: the best kept validation score",
        "ensemble": "beyond the paper: the output average of all networks"}


def _f(x: Any, digits: int = 3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def table(results: dict[str, Any]) -> str:
    """``table.md``: our cosines beside the paper's 1.0 / 0.86."""
    rows, cfg = results["rows"], results["config"]
    cnt_keys = {k for k in LABELS if k.startswith("theta") or k == "ensemble"}
    head = ["method", "sim cosine", "real cosine (stand-in)", "sim timing error (ms)",
            "sim: random / metric", "real, plant only", "paper sim", "paper real"]
    lines = ["# Drum strikes (paper Table 6): strict 10 ms cosine similarity", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, label in LABELS.items():
        r = rows.get(key)
        if r is None:
            continue
        if key == "phi":
            cells = [label, "impossible", "impossible", "—", "no labels: no target commands exist",
                     "—", "—", "—"]
        else:
            cnt = key in cnt_keys
            cells = [label, _f(r["sim"]), _f(r["real"]), _f(r["sim_ms_error"], 2),
                     f"{_f(r['sim_random'])} / {_f(r['sim_metric'])}", _f(r["real_plant_only"]),
                     _f(PAPER["cnt"]["sim"], 2) if cnt else "—", _f(PAPER["cnt"]["real"], 2) if cnt else "—"]
        lines.append("| " + " | ".join(cells) + " |")
    perf = results["performance"]
    lines += [
        "",
        f"- budget `{results['budget']}`"
        + (f", recipe `{cfg.recipe}` (beyond the paper)" if cfg.recipe != "paper" else "")
        + f": {results['steps']} steps ({results['samples_seen']} windows), "
        f"stop: {results['stop_reason']}, training {results['train_wall_s']:.0f} s, total "
        f"{results['wall_s']:.0f} s; conv policy {list(cfg.hidden)}, batch {cfg.batch_size}, dense critic, "
        f"strict closed-loop validation, headroom {cfg.headroom:g}"
        + (f", critic {PlantCorners().describe()}" if cfg.corners else "")
        + (f", rebound penalty {cfg.rebound_penalty:g}" if cfg.rebound_penalty else "")
        + (f", height penalty {cfg.height_penalty:g} above {HEIGHT_FREE:g} rad" if cfg.height_penalty else "")
        + (f", critic aims {cfg.aim_ms:+g} ms from the bin centre" if cfg.aim_ms else "")
        + (f", exploration noise {cfg.explore_sigma:g} rad/s" if cfg.explore_sigma else "")
        + "; "
        f"inference network ({PICK[cfg.selection]}): {results['chosen']}.",
        f"- sim: {results['sim_set']['random']} held-out playable random rhythms + "
        f"{results['sim_set']['metric']} metric patterns, {cfg.test_duration_ms / 1000:g} s each, nominal "
        "plant; mean per-rhythm cosine.",
        f"- real (our stand-in): {perf['onsets']} onsets over {perf['duration_s']:.0f} s ({perf['source']}), "
        "mismatched plant (tau x1.15, restitution x0.85, command limit x0.9, 2 ms delay), audio at "
        "44.1 kHz, librosa onset detection (latency "
        f"{results['detector_latency_ms']:.2f} ms calibrated on a click track). 'plant only' scores the "
        "plant's onsets before audio.",
        "- Everything about the plant and the stand-in is our choice; the paper does not describe them.",
    ]
    parts = [(LABELS[k], rows[k]["sim_breakdown"]) for k in LABELS if "sim_breakdown" in rows.get(k, {})]
    if parts:
        lines += ["", "Where the sim cosine is lost (all sim rhythms; `sim_breakdown` in results.json): "
                  "target bins hit / missed, onsets stray (in a bin without a target; of those early / late "
                  "= in the bin just before / after a missed target), extra (a second onset in a target "
                  "bin), and the ms within its 10 ms bin at which each onset lands (0..9).", "",
                  "| method | hit / missed | stray (early / late) | extra | onsets by ms in bin |",
                  "|---|---|---|---|---|"]
        lines += [f"| {label} | {b['hit']} / {b['missed']} | {b['stray']} ({b['early']} / {b['late']}) | "
                  f"{b['extra']} | {' '.join(str(c) for c in b['phase'])} |" for label, b in parts]
    return "\n".join(lines) + "\n"


def plot_performance(path: Path, performance: Rhythm, cnt: Playback, chosen: int, label: str,
                     scripted: Playback, start_s: float, cfg: DrumConfig) -> None:
    """Piano roll of 2 s of the performance (target bins; onsets of the chosen network, row
    ``chosen`` of ``cnt`` named ``label``, and of the scripted controller, on the mismatched
    plant) and the stick angle under it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t1 = min(start_s * 1000.0 + 2000.0, float(performance.duration_ms))
    t0 = max(0.0, t1 - 2000.0)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 5), dpi=120, sharex=True,
                                 gridspec_kw={"height_ratios": [1, 1.4]})
    targets = performance.onsets_ms[(performance.onsets_ms >= t0) & (performance.onsets_ms < t1)]
    for tau in targets:
        start = math.floor(tau / cfg.bin_ms) * cfg.bin_ms
        ax.axvspan(start, start + cfg.bin_ms, ymin=0.68, ymax=0.98, color="0.75")
    lanes = [("target bins", targets, 2.5), (f"{label} (CNT)", cnt.onset_times(chosen), 1.5),
             ("scripted", scripted.onset_times(0), 0.5)]
    for _, times, y in lanes[1:]:
        sel = times[(times >= t0) & (times < t1)]
        ax.vlines(sel, y - 0.4, y + 0.4, lw=1.5)
    ax.set_yticks([y for _, _, y in lanes], [name for name, _, _ in lanes])
    ax.set_ylim(0, 3.2)
    ax.set_title("Performance (mismatched plant): target bins vs produced onsets")
    t = np.arange(int(t0), int(t1))
    bx.plot(t, cnt.phi[chosen, int(t0):int(t1)].numpy(), label=f"{label} (CNT)", lw=1.2)
    bx.plot(t, scripted.phi[0, int(t0):int(t1)].numpy(), label="scripted", lw=1.0, alpha=0.7)
    bx.set_ylabel("stick angle phi (rad)")
    bx.set_xlabel("time (ms)")
    bx.legend(loc="upper right")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
