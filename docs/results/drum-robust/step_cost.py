"""Milliseconds per drum critic call and per training step, with and without ``--corners``.

    OMP_NUM_THREADS=1 PYTHONPATH=src .venv/bin/python docs/results/drum-robust/step_cost.py

Paper budget's batch (256), three networks, `--headroom 1.5 --rebound-penalty 0.25`; the
step is the trainer's whole step (forward, critic, Eq. 1-3, backward, Adam), averaged over 40.
"""

from __future__ import annotations

import time

import torch

from cntrain.experiments import drum as exp
from cntrain.tasks import drum_material as material

torch.set_num_threads(1)
for corners in (False, True):
    cfg = exp.config_for("paper", headroom=1.5, rebound_penalty=0.25, corners=corners, quiet=True)
    trainer = exp.make_trainer(cfg)
    pool = material.training_windows(64, cfg.task, seed=1)
    x, y = pool[:256], torch.randn(3, 256, 40)
    critic = trainer.critic
    for _ in range(3):
        critic(x, y)
    t0 = time.perf_counter()
    for _ in range(20):
        critic(x, y)
    crit_ms = (time.perf_counter() - t0) / 20 * 1e3
    t0 = time.perf_counter()
    trainer.fit(pool, 40, pool[:64], eval_every=10**9, patience=None)
    step_ms = (time.perf_counter() - t0) / 40 * 1e3
    print(f"corners={corners}: critic {crit_ms:.1f} ms per call, training step {step_ms:.1f} ms")
