"""planner25 scoring plans by the 25-step return plus the DP grid's value (the critic of
`--terminal-value dp`), run in the real env on the 100 episodes of reset(seed=10000..10099):
the cold CEM of the CLI (400 x 10, 40 elites, best sequence applied) and the same CEM started from
three constant means (0, +2, -2; the best of the three kept); the value with 175 steps to go (what
CNT's critic uses, the network does not see the time) or with the exact steps left (200 - t - 25).

    cd docs/results/pendulum-terminal-dp
    OMP_NUM_THREADS=1 python planner_dp.py > planner_dp.txt
"""

import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))

from cem_check import SEEDS  # noqa: E402
from planner_variants import CEM  # noqa: E402

from cntrain.baselines.pendulum_control import DPController  # noqa: E402
from cntrain.tasks import pendulum  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    dp = DPController()
    r_dp, _ = pendulum.run_episodes(dp, SEEDS, apply=1)
    print(f"dp (greedy on the grid, re-planned every step): mean {r_dp.mean():.2f}")
    for starts in ((0.0,), (0.0, 2.0, -2.0)):
        for togo in ("175", "exact"):
            def planner(obs: np.ndarray, t: int = 0, starts=starts, togo=togo) -> np.ndarray:
                value = dp.terminal(175 if togo == "175" else max(0, 200 - t - 25))
                critic = pendulum.make_critic(terminal=value)
                x = torch.as_tensor(obs, dtype=torch.float64)
                plans, rets = zip(*(CEM(critic, mean=m).search(x) for m in starts), strict=True)
                k = torch.stack(rets).argmax(0)
                return torch.stack(plans)[k, torch.arange(x.shape[0])].float().numpy()

            t0 = time.time()
            r, _ = pendulum.run_episodes(planner, SEEDS)
            print(f"planner25 + DP value ({togo} steps to go), CEM from {len(starts)} mean(s): "
                  f"mean {r.mean():.2f}, "
                  f"{int((r < r_dp - 50).sum())} of 100 episodes > 50 below DP ({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
