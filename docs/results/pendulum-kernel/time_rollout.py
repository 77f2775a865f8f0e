"""Milliseconds per call of the pendulum critic's rollout, compiled kernel against the torch loop,
on one training batch (3 networks x 256 states x 25 torques), one thread.

    .venv/bin/python docs/results/pendulum-kernel/time_rollout.py   # output: time_rollout.txt
"""

import time

import torch

from cntrain.tasks import pendulum as task

torch.set_num_threads(1)
gen = torch.Generator().manual_seed(0)
x = task.sample_states(256, gen)
y = torch.rand(3, 256, 25, generator=gen) * 4 - 2
for fn in (task.rollout, task.rollout_loop):
    fn(x, y)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(200):
            fn(x, y)
        best = min(best, (time.perf_counter() - t0) / 200 * 1e3)
    print(f"{fn.__name__}: {best:.3f} ms per call (best of 5 x 200)")
