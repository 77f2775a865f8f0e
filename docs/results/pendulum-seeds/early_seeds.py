"""How early do seeds find a good controller?  For training seeds A..B-1 the quick recipe trains
4,000 steps; after 2,000 and 4,000 steps the best of the three networks flies 500 simulated
reset-like episodes (the same states for every seed).  Prints: seed, [best return at 2k, at 4k],
seconds.

    .venv/bin/python docs/results/pendulum-seeds/early_seeds.py 0 12    # and 12 24; output: early_seeds.txt
"""

import sys
import time

import torch

from cntrain.core.trainer import CollaborativeTrainer
from cntrain.experiments.pendulum import _sampler, cnt_schedule_steps, config_for
from cntrain.tasks import pendulum as task

torch.set_num_threads(1)
x0 = task.reset_states(500, torch.Generator().manual_seed(424242))
for seed in range(int(sys.argv[1]), int(sys.argv[2])):
    cfg = config_for("quick", seed=seed)
    tr = CollaborativeTrainer(task.make_policy, task.make_critic(), lr=cfg.lr, batch_size=cfg.batch_size,
                              seed=cfg.seed, lr_schedule=cfg.lr_schedule, lr_final=cfg.lr_final,
                              schedule_steps=cnt_schedule_steps(cfg), quiet=True)
    xv = task.sample_states(cfg.n_val, torch.Generator().manual_seed(1_000_003 + seed))
    t = time.perf_counter()
    out = []
    for stop in (2000, 4000):
        tr.fit(_sampler(cfg), max_steps=stop, val_inputs=xv, eval_every=2000, patience=None)
        out.append(max(float(task.simulate_episodes(tr.ensemble.network(i), x0).mean()) for i in range(3)))
    print(seed, [round(v, 1) for v in out], round(time.perf_counter() - t, 1), flush=True)
