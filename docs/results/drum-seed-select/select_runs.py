"""Would validation on perturbed plants have picked the runs that hold up on the stand-in?

    OMP_NUM_THREADS=1 PYTHONPATH=src .venv/bin/python docs/results/drum-seed-select/select_runs.py RUN_DIR...

For every finished drum run: rebuild its trainer from ``RUN_DIR/config.json``, restore the kept
networks (``checkpoints/cnt.pt``) and play the run's own *validation* rhythms (16 random + 16
metric, seeds 2000 + seed and 2001 + seed: never test material) closed loop on the nominal plant
and on ``PLANTS`` random plants of the family the spec gives for the real robot's mismatch (tau,
restitution, command limit each x U[0.8, 1.2], actuation delay 0-3 ms; fixed seed, the same plants
for every run).  Prints both validation scores beside the run's test scores from results.json;
the stand-in itself is not played.  The selection rule: the run whose networks have the best mean
of (nominal validation + perturbed validation) / 2.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from cntrain.experiments import drum as exp
from cntrain.tasks import drum as task
from cntrain.tasks import drum_material as material

PLANTS = 8
torch.set_num_threads(1)
family = task.PlantSpread(0.2, 3, groups=PLANTS)
plants = family.draw(exp.DrumConfig().plant, torch.arange(8.0))  # fixed draw (seeded by these bytes)
print("perturbed plants:", [(round(p.tau_s / 0.02, 3), round(p.restitution / 0.6, 3), round(p.u_max / 30, 3),
                             p.delay_ms) for p in plants])
fields = {f.name for f in dataclasses.fields(exp.DrumExperimentConfig)} - {"task", "out", "rhythm_file"}
table = []
for arg in sys.argv[1:]:
    run = Path(arg)
    saved = json.loads((run / "config.json").read_text())
    cfg = exp.config_for(saved["budget"], **{k: tuple(v) if isinstance(v, list) else v
                                             for k, v in saved.items() if k in fields and k != "budget"})
    trainer = exp.make_trainer(dataclasses.replace(cfg, quiet=True, validation="strict"))
    trainer.restore(run / "checkpoints" / "cnt.pt")
    nets = [n.eval() for n in trainer.kept().networks]
    rhythms = (material.random_rhythms(cfg.n_val_rhythms, cfg.task, seed=2000 + cfg.seed)[0]
               + material.metric_patterns(cfg.n_val_metric, cfg.task, 2000 + cfg.seed + 1))
    with torch.no_grad():
        nominal = [float(np.mean(c)) for c in exp.sim_cosines(nets, rhythms, cfg.task)[0]]
        perturbed = np.mean([[float(np.mean(c)) for c in exp.sim_cosines(nets, rhythms, cfg.task, p)[0]]
                             for p in plants], axis=0).tolist()
    rows = json.loads((run / "results.json").read_text())["rows"]
    test = [(rows[f"theta{i + 1}"]["sim"], rows[f"theta{i + 1}"]["real"]) for i in range(len(nets))]
    score = float(np.mean([(a + b) / 2 for a, b in zip(nominal, perturbed, strict=True)]))
    table.append((score, run.name))
    print(f"{run.name}: selection score {score:.3f}")
    for i in range(len(nets)):
        print(f"  theta{i + 1}: validation nominal {nominal[i]:.3f} perturbed {perturbed[i]:.3f} | "
              f"test sim {test[i][0]:.3f} real {test[i][1]:.3f}")
best = max(table)
print(f"selected: {best[1]} (score {best[0]:.3f}); ranking: " + ", ".join(f"{n} {s:.3f}" for s, n in sorted(table)[::-1]))
