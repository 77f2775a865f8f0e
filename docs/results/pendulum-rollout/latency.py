"""Per-query latency of RolloutPlanner for one episode at a time (a single robot): K 256 / sigma 1.5
and K 64 / sigma 1.0 around the recipe's seed-0 network, one thread.  From the repository root:

    python docs/results/pendulum-rollout/latency.py
"""

import time

import gymnasium as gym
import numpy as np
import torch

from cntrain.baselines.pendulum_control import RolloutPlanner
from cntrain.core.checkpoint import load
from cntrain.tasks import pendulum

torch.set_num_threads(1)
net = load("docs/results/pendulum-energy/e100-s0/policy.pt")
for k, sigma in ((256, 1.5), (64, 1.0)):
    planner = RolloutPlanner(pendulum.network_planner(net), candidates=k, sigma=sigma)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=10000)
    times = []
    for t in range(0, 200, 5):
        t0 = time.perf_counter()
        plan = planner(obs[None].astype(np.float32), t)
        times.append(time.perf_counter() - t0)
        for j in range(5):
            obs, *_ = env.step(plan[0, j : j + 1])
    print(f"K={k}: per query (one episode) median {np.median(times) * 1e3:.1f} ms, "
          f"max {max(times) * 1e3:.1f} ms, first query {times[0] * 1e3:.1f} ms")
