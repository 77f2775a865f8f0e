"""Which parameters to keep, measured on one set of training runs (drum, beyond the paper).

Each run was trained once with ``--validation-history``: at every validation (every 250
steps) the three networks played the 16 + 16 validation rhythms closed loop on the nominal
plant and on the slow and fast corners, and their per-plant strict cosines and parameters
were saved.  The kept parameters do not steer training (no patience, no restore), so every
``--validation`` rule picks from the same trajectory what a run with that rule would keep.
For each rule this script keeps each network at its best combined score (the trainer's
rule: the first best), picks the inference network (``--selection random``: the paper's
seeded draw; ``--selection best``: the highest kept score) and scores the kept networks on
the held-out rhythms ("sim") and on the stand-in ("real"), exactly as ``cntrain reproduce
drum`` does.  Only validation data decides what is kept; the test sets only score it.

A third pick, added 2026-12-18 (``slow pick``): the kept network whose kept parameters
validated best on the slow corner, from the observation that at ``--rebound-penalty 0.5``
the networks that fail the stand-in strike later in their bins (seeds 14-19); a held-out
test of it is on runs not used to form it.  ``--strict-only`` scores only the strict rule.

    python docs/results/drum-selection/rules.py [--strict-only] runs/drum-hist-s0 ... > OUT.md
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cntrain.experiments import drum as exp
from cntrain.tasks import drum_real as real

RULES: list[tuple[str, exp.Validation, float]] = [
    ("strict (default)", "strict", 0.95), ("robust (mean)", "robust", 0.95), ("worst", "worst", 0.95),
    ("floor 0.90", "floor", 0.90), ("floor 0.95", "floor", 0.95), ("floor 0.97", "floor", 0.97),
    # added after the rows above were seen (the strict-kept networks below 0.90 on the stand-in
    # are those whose slow corner validates near 0.4-0.5): not a held-out choice
    ("floor 0.50 (post hoc)", "floor", 0.50), ("floor 0.70 (post hoc)", "floor", 0.70),
]


def load_config(run: Path) -> exp.DrumExperimentConfig:
    doc = json.loads((run / "config.json").read_text())
    over: dict[str, Any] = {}
    for k, v in doc.items():
        if k in ("budget", "task", "out", "init_from", "rhythm_file"):
            continue
        over[k] = tuple(v) if isinstance(v, list) else v
    cfg = exp.config_for(doc["budget"], out=run, **over)
    assert json.loads(json.dumps(dataclasses.asdict(cfg.task))) == doc["task"], "task constants differ"
    return cfg


def keep(scores: np.ndarray) -> tuple[list[int], list[float]]:
    """``scores: [validations, networks]`` -> each network's kept validation (first best) and score."""
    idx = [int(np.argmax(scores[:, i])) for i in range(scores.shape[1])]
    return idx, [float(scores[v, i]) for i, v in enumerate(idx)]


def main(runs: list[Path], rules: list[tuple[str, exp.Validation, float]]) -> None:
    latency = real.detection_latency_ms()
    counts = {name: {"random": 0, "best": 0, "slow": 0, "networks": 0} for name, _, _ in rules}
    for run in runs:
        cfg = load_config(run)
        hist = torch.load(run / "checkpoints" / "validation_history.pt", weights_only=False)
        per_plant = np.array(hist["scores"])  # [validations, networks, plants]
        picks = {}
        for name, rule, floor in rules:
            combined = np.stack([exp.combine_plant_scores(s, rule, floor) for s in per_plant])
            picks[name] = keep(combined)
        unique = sorted({(v, i) for idx, _ in picks.values() for i, v in enumerate(idx)})
        nets = [exp.policy_network(cfg, hist["params"][v][i]).eval() for v, i in unique]
        performance = real.human_performance(cfg.task)
        rows, _ = exp.evaluate(nets, exp.held_out_rhythms(cfg), performance, cfg, latency)
        score = {u: r for u, r in zip(unique, rows, strict=True)}
        own = json.loads((run / "results.json").read_text())
        for name, rule, floor in rules:  # the run's own rule must give the run's own figures
            if rule == cfg.validation and (rule != "floor" or floor == cfg.robust_floor):
                for i, v in enumerate(picks[name][0]):
                    mine, theirs = score[(v, i)], own["rows"][f"theta{i + 1}"]
                    assert (mine["sim"], mine["real"]) == (theirs["sim"], theirs["real"]), (run, name, i)
        rnd = int(torch.randint(cfg.n_networks, (1,), generator=torch.Generator().manual_seed(cfg.seed)))
        print(f"## {run.name} (seed {cfg.seed}; random pick theta_{rnd + 1}; {len(per_plant)} validations)")
        print("| rule | kept at step (theta_1 / 2 / 3) | validation: nominal / slow / fast of each | "
              "sim | real | best pick | slow pick | both goals: random / best / slow |")
        print("|---|---|---|---|---|---|---|---|")
        for name, _, _ in rules:
            idx, kept = picks[name]
            best = max(range(cfg.n_networks), key=lambda i: kept[i])
            slow = max(range(cfg.n_networks), key=lambda i: per_plant[idx[i], i, 1])
            r = [score[(v, i)] for i, v in enumerate(idx)]
            ok = [x["sim"] >= 0.99 and x["real"] >= 0.90 for x in r]
            counts[name]["random"] += ok[rnd]
            counts[name]["best"] += ok[best]
            counts[name]["slow"] += ok[slow]
            counts[name]["networks"] += sum(ok)
            sims = " / ".join(f"{x['sim']:.4f}" for x in r)
            reals = " / ".join(f"{x['real']:.3f}" for x in r)
            val = " ; ".join("/".join(f"{c:.3f}" for c in per_plant[v, i]) for i, v in enumerate(idx))
            print(f"| {name} | {' / '.join(str((v + 1) * cfg.eval_every) for v in idx)} | {val} | "
                  f"{sims} | {reals} | "
                  f"theta_{best + 1} | theta_{slow + 1} | "
                  + " / ".join("yes" if ok[k] else "no" for k in (rnd, best, slow)) + " |")
        print()
    print(f"## Over {len(runs)} runs: chosen network meeting both goals (sim >= 0.99, real >= 0.90)")
    print("| rule | random pick (paper) | best pick | slow pick | networks meeting both |")
    print("|---|---|---|---|---|")
    for name, c in counts.items():
        print(f"| {name} | {c['random']} of {len(runs)} | {c['best']} of {len(runs)} | "
              f"{c['slow']} of {len(runs)} | {c['networks']} of {3 * len(runs)} |")


if __name__ == "__main__":
    args = sys.argv[1:]
    main([Path(a) for a in args if a != "--strict-only"], RULES[:1] if "--strict-only" in args else RULES)
