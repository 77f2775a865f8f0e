"""Onset breakdown of a finished drum run's networks on the held-out sim set.

    OMP_NUM_THREADS=1 PYTHONPATH=src .venv/bin/python docs/results/drum-timing/breakdown.py RUN_DIR [--final]

Rebuilds the run's trainer from ``RUN_DIR/config.json``, restores ``checkpoints/cnt.pt`` and
plays the test rhythms (the experiment's protocol) with each network's kept parameters, or
with ``--final`` its parameters at the last step.  Prints per network the sim cosine, the
counts of :func:`cntrain.tasks.drum.onset_breakdown` and how far the onsets land from the
centre of the nearest target bin (those within 15 ms of one).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from cntrain.experiments import drum as exp
from cntrain.tasks import drum as task

run = Path(sys.argv[1])
saved = json.loads((run / "config.json").read_text())
fields = {f.name for f in dataclasses.fields(exp.DrumExperimentConfig)} - {"task", "out", "rhythm_file"}
cfg = exp.config_for(saved["budget"], **{k: tuple(v) if isinstance(v, list) else v
                                         for k, v in saved.items() if k in fields and k != "budget"})
tcfg = cfg.task
trainer = exp.make_trainer(dataclasses.replace(cfg, quiet=True))
trainer.restore(run / "checkpoints" / "cnt.pt")
final = "--final" in sys.argv[2:]
nets = [n.eval() for n in (trainer.ensemble.networks() if final else trainer.kept().networks)]
sim_set = exp.held_out_rhythms(cfg)
cos, played = exp.sim_cosines(nets, sim_set, tcfg)
n, width = len(sim_set), tcfg.bin_ms
print(f"{run} ({'parameters at the last step' if final else 'kept parameters'})")
for i in range(len(nets)):
    parts, offsets = [], []
    for j, rhythm in enumerate(sim_set):
        produced = played.onset_times(i * n + j)
        parts.append(task.onset_breakdown(rhythm.onsets_ms, produced, rhythm.duration_ms, width))
        centres = np.unique(np.floor(np.asarray(rhythm.onsets_ms) / width)) * width + (width - 1) / 2
        for onset in produced:
            d = onset - centres
            if len(d) and np.abs(d).min() <= 15:
                offsets.append(float(d[np.abs(d).argmin()]))
    total = task.merge_breakdowns(parts)
    off = np.array(offsets)
    print(f"theta{i + 1}: sim {np.mean(cos[i]):.3f}  " + "  ".join(f"{k} {v}" for k, v in total.items()))
    print(f"   onset - target bin centre: mean {off.mean():+.2f} ms, std {off.std():.2f}, beyond +-5 ms "
          f"(outside the bin) {np.mean(np.abs(off) > 5):.3f}")
