"""Where a drum run's kept networks go wrong on the held-out sim set.

    OMP_NUM_THREADS=1 python docs/results/drum-selection/errors.py RUN_DIR

Rebuilds the run's trainer from RUN_DIR/config.json, restores checkpoints/cnt.pt and plays the
test rhythms with each network's kept parameters (the experiment's protocol). Prints, per
network, the wrong onsets (in a bin without a target, or a second onset in a target bin) by the
time since the onset before them (< 20 ms: a rebound or double strike), the missed target bins
by the interval since the target before them (a regular pulse repeats one interval), and both
counts for the random rhythms and the metric patterns.
"""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from cntrain.experiments import drum as exp

run = Path(sys.argv[1])
saved = json.loads((run / "config.json").read_text())
fields = {f.name for f in dataclasses.fields(exp.DrumExperimentConfig)} - {"task", "out", "rhythm_file"}
cfg = exp.config_for(saved["budget"], **{k: tuple(v) if isinstance(v, list) else v
                                         for k, v in saved.items() if k in fields and k != "budget"})
trainer = exp.make_trainer(dataclasses.replace(cfg, quiet=True))
trainer.restore(run / "checkpoints" / "cnt.pt")
nets = [n.eval() for n in trainer.kept().networks]
sim_set = exp.held_out_rhythms(cfg)
cos, played = exp.sim_cosines(nets, sim_set, cfg.task)
n, width = len(sim_set), cfg.task.bin_ms
edges = [0, 20, 60, 100, 200, np.inf]
print(f"{run}: {cfg.n_test_random} random rhythms, then {cfg.n_test_metric} metric patterns")
for i in range(len(nets)):
    wrong_gap, miss_gap = [], []
    by_set = {"random": [0, 0], "metric": [0, 0]}
    for j, rhythm in enumerate(sim_set):
        part = by_set["random" if j < cfg.n_test_random else "metric"]
        produced = np.sort(np.asarray(played.onset_times(i * n + j), dtype=float))
        targets = np.sort(np.asarray(rhythm.onsets_ms, dtype=float))
        target_bins = set((targets // width).astype(int).tolist())
        seen: dict[int, int] = {}
        for k, t in enumerate(produced):
            b = int(t // width)
            if b not in target_bins or seen.get(b, 0):
                wrong_gap.append(t - produced[k - 1] if k else np.inf)
                part[0] += 1
            seen[b] = seen.get(b, 0) + 1
        produced_bins = set((produced // width).astype(int).tolist())
        for k, t in enumerate(targets):
            if int(t // width) not in produced_bins:
                miss_gap.append(t - targets[k - 1] if k else np.inf)
                part[1] += 1
    hist = np.histogram(wrong_gap, edges)[0]
    print(f"theta{i + 1}: sim {np.mean(cos[i]):.4f}; {len(wrong_gap)} wrong onsets, ms since the one before: "
          + ", ".join(f"[{edges[q]:g}, {edges[q + 1]:g}) {hist[q]}" for q in range(len(hist))))
    print(f"   {len(miss_gap)} missed targets, ms since the target before: "
          + " ".join(f"{g:.0f}" for g in sorted(miss_gap)))
    print(f"   (wrong onsets, missed targets): random rhythms {tuple(by_set['random'])}, "
          f"metric patterns {tuple(by_set['metric'])}")
