"""Where a saved CNT policy loses to the DP optimum: per-episode returns of the policy (25 planned /
5 applied) and of the DP row (300 x 301 grid, 41 torques, re-planned every step) on the 100 real
episodes of reset(seed=10000..10099), largest losses first, with th every 5 steps.

    cd docs/results/pendulum-energy
    OMP_NUM_THREADS=1 python gap_dp.py e100-s0/policy.pt > gap_dp.txt
"""

import sys

import numpy as np
import torch

from cntrain import load
from cntrain.baselines.pendulum_control import DPController
from cntrain.tasks import pendulum

SEEDS = range(10_000, 10_100)


def main() -> None:
    torch.set_num_threads(1)
    r_dp, th_dp = pendulum.run_episodes(DPController(), SEEDS, apply=1, record_theta=True)
    net = pendulum.network_planner(load(sys.argv[1]))
    r_cnt, th_cnt = pendulum.run_episodes(net, SEEDS, apply=5, record_theta=True)
    assert th_dp is not None and th_cnt is not None
    gap = r_cnt - r_dp
    order = np.argsort(gap)
    share = np.cumsum(gap[order]) / gap.sum()
    print(f"mean: CNT {r_cnt.mean():.2f}, DP {r_dp.mean():.2f}, gap {gap.mean():.2f}")
    print(f"share of the gap in the worst 5 / 10 / 20 episodes: "
          f"{share[4]:.2f} / {share[9]:.2f} / {share[19]:.2f}")
    print("gaps, largest first:", " ".join(f"{g:.1f}" for g in gap[order]))
    for e in order[:6]:
        print(f"episode {e}: CNT {r_cnt[e]:.1f}, DP {r_dp[e]:.1f}, start th {th_dp[e, 0]:+.2f}")
        print("   th every 5 steps, DP: ", " ".join(f"{v:+.2f}" for v in th_dp[e, :80:5]))
        print("   th every 5 steps, CNT:", " ".join(f"{v:+.2f}" for v in th_cnt[e, :80:5]))


if __name__ == "__main__":
    main()
