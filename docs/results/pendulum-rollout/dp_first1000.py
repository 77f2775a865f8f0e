"""The DP row (300 x 301 grid, 41 torques, re-planned every step) on the first 1,000 episodes of
reset(seed=10000..), beside the rollout rows' first 1,000:  OMP_NUM_THREADS=1 python dp_first1000.py"""
import torch

from cntrain.baselines.pendulum_control import DPController
from cntrain.tasks import pendulum

torch.set_num_threads(1)
r, _ = pendulum.run_episodes(DPController(), range(10_000, 11_000), apply=1)
print(f"DP, first 100: {r[:100].mean():.2f}; first 1,000: {r.mean():.2f} (std {r.std():.2f})")
