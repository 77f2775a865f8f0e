"""Failing episodes per seed: each kept network (policy.pt) flies 2,000 reset-like episodes in the
batched dynamics; prints the mean, the share of returns below -400 and where those start.

    .venv/bin/python docs/results/pendulum-seeds/failures.py   # output: failures.txt
"""

from pathlib import Path

import numpy as np
import torch

from cntrain.core.checkpoint import load
from cntrain.tasks import pendulum as task

torch.set_num_threads(1)
here = Path(__file__).parent
x0 = task.reset_states(2000, torch.Generator().manual_seed(77))
th0 = task.obs_to_state(x0)[0].numpy()
for seed in range(4):
    r = task.simulate_episodes(load(here / f"s{seed}" / "policy.pt"), x0).numpy()
    bad = r < -400
    print(f"seed {seed}: mean {r.mean():.1f}, median {np.median(r):.1f}, below -400: {bad.mean():.1%}"
          f" (mean |th0| there {np.abs(th0[bad]).mean():.2f} rad), mean of the rest {r[~bad].mean():.1f}")
