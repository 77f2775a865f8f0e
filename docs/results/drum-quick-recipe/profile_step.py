"""Where a training step of the recommended drum recipe goes (cProfile, one thread, 500 steps).

    OMP_NUM_THREADS=1 python docs/results/drum-quick-recipe/profile_step.py

Prints the total time and the 25 most expensive calls by cumulative time (the critic:
``drum.py:critic``; its smoothing products: ``_smooth``; the policy's backward: ``run_backward``).
"""

import cProfile
import pstats
import tempfile
import time
from pathlib import Path

import torch

from cntrain.experiments import drum
from cntrain.tasks import drum_material as material

torch.set_num_threads(1)
cfg = drum.config_for("quick", "recommended", max_steps=500, replay_rounds=0, quiet=True,
                      out=Path(tempfile.mkdtemp()) / "run")
pool = material.training_windows(cfg.n_train_rhythms, cfg.task, seed=1000)
val = material.training_windows(cfg.n_val_rhythms, cfg.task, seed=2000)
trainer = drum.make_trainer(cfg)
t0 = time.perf_counter()
prof = cProfile.Profile()
prof.enable()
trainer.fit(pool, max_steps=500, val_inputs=val, eval_every=250)
prof.disable()
print(f"500 steps: {time.perf_counter() - t0:.1f} s")
pstats.Stats(prof).sort_stats("cumulative").print_stats(25)
