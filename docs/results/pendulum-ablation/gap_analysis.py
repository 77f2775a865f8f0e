"""Where does CNT lose to the true-model planner?  Per-episode returns of a saved CNT
policy and of planner25 (CEM, 25 planned / 5 applied, the experiment's settings) on the
same 100 real-env episodes, largest losses first, with the angles the pendulum passes.

    OMP_NUM_THREADS=1 .venv/bin/python docs/results/pendulum-ablation/gap_analysis.py RUN/checkpoints/policy.pt
"""

import sys

import numpy as np
import torch

from cntrain import load
from cntrain.baselines.pendulum_control import CEMPlanner
from cntrain.tasks import pendulum as task

torch.set_num_threads(1)
seeds = range(10_000, 10_100)
net = load(sys.argv[1])
r_cnt, th_cnt = task.run_episodes(task.network_planner(net), seeds, apply=5, record_theta=True)
r_cem, th_cem = task.run_episodes(CEMPlanner(25, 400, 40, 10, 0), seeds, apply=5, record_theta=True)
assert th_cnt is not None and th_cem is not None
gap = r_cnt - r_cem
print(f"mean: CNT {r_cnt.mean():.2f}, planner25 {r_cem.mean():.2f}, gap {gap.mean():.2f}")
print(f"episodes where CNT is worse by > 1: {(gap < -1).sum()}, better by > 1: {(gap > 1).sum()}")
worst = np.argsort(gap)[:8]
print(f"the 8 largest losses add up to {gap[worst].sum() / len(gap):.2f} of the mean gap")
for e in worst:
    print(f"episode {e}: CNT {r_cnt[e]:.1f}, planner {r_cem[e]:.1f}, start th {th_cnt[e, 0]:+.2f}")
    print("   th every 5 steps, CNT:    ", " ".join(f"{v:+.2f}" for v in th_cnt[e, :80:5]))
    print("   th every 5 steps, planner:", " ".join(f"{v:+.2f}" for v in th_cem[e, :80:5]))
