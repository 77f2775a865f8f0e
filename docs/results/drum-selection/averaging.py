"""Averaging instead of picking (drum, beyond the paper), on the runs of ``rules.py``.

From each run's ``checkpoints/validation_history.pt`` (the networks' parameters at every
validation), scores on the held-out rhythms ("sim") and the stand-in ("real"), as
``cntrain reproduce drum`` does:

* ``kept``: each network at its best strict validation (the run's own theta_1..3);
* ``ensemble``: the mean of the three kept networks' commands (``EnsembleAverage``);
* ``swa K``: each network's parameters averaged over its last K validations (weights, not
  commands; steps 10,000 - 250 (K - 1) .. 10,000);
* ``swa K ensemble``: the mean command of those three averaged networks.

    cd docs/results/drum-selection && python averaging.py ../../../runs/drum-hist-s0 ... > averaging.md
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from rules import load_config

from cntrain.core.ensemble import EnsembleAverage
from cntrain.experiments import drum as exp
from cntrain.tasks import drum_real as real

WINDOWS = (4, 10, 20)


def main(runs: list[Path]) -> None:
    latency = real.detection_latency_ms()
    summary: dict[str, list[tuple[float, float]]] = {}
    for run in runs:
        cfg = load_config(run)
        hist = torch.load(run / "checkpoints" / "validation_history.pt", weights_only=False)
        nominal = np.array(hist["scores"])[:, :, 0]  # [validations, networks]

        kept = [exp.policy_network(cfg, hist["params"][int(np.argmax(nominal[:, i]))][i]).eval()
                for i in range(cfg.n_networks)]
        policies: dict[str, torch.nn.Module] = {f"kept theta_{i + 1}": n for i, n in enumerate(kept)}
        policies["ensemble of kept"] = EnsembleAverage(kept).eval()
        for k in WINDOWS:
            avg = []
            for i in range(cfg.n_networks):
                states = [hist["params"][v][i] for v in range(max(0, len(nominal) - k), len(nominal))]
                mean = {name: torch.stack([s[name] for s in states]).mean(0)
                        if states[0][name].is_floating_point() else states[-1][name] for name in states[0]}
                avg.append(exp.policy_network(cfg, mean).eval())
                policies[f"swa {k} theta_{i + 1}"] = avg[-1]
            policies[f"swa {k} ensemble"] = EnsembleAverage(avg).eval()
        names = list(policies)
        rows, _ = exp.evaluate([policies[n] for n in names], exp.held_out_rhythms(cfg),
                               real.human_performance(cfg.task), cfg, latency)
        print(f"## {run.name}")
        print("| policy | sim | real | both goals |")
        print("|---|---|---|---|")
        for n, r in zip(names, rows, strict=True):
            ok = r["sim"] >= 0.99 and r["real"] >= 0.90
            print(f"| {n} | {r['sim']:.4f} | {r['real']:.3f} | {'yes' if ok else 'no'} |")
            key = n.replace("theta_1", "theta_k").replace("theta_2", "theta_k").replace("theta_3", "theta_k")
            summary.setdefault(key, []).append((r["sim"], r["real"]))
        print()
    print(f"## Over {len(runs)} runs")
    print("| policy | sim: mean / min | real: mean / min | meeting both |")
    print("|---|---|---|---|")
    for key, vals in summary.items():
        s, r = np.array(vals).T
        ok = int(np.sum((s >= 0.99) & (r >= 0.90)))
        print(f"| {key} | {s.mean():.4f} / {s.min():.4f} | {r.mean():.3f} / {r.min():.3f} | "
              f"{ok} of {len(vals)} |")


if __name__ == "__main__":
    main([Path(a) for a in sys.argv[1:]])
