"""Is the DP terminal value wrong, or does the planner fail to maximise it?

For the 100 start states of reset(seed=10000..10099), the first query of planner25 scored by the
25-step return plus the DP grid's value with 175 steps to go (the critic of `--terminal-value dp`),
on the same 300 x 301 x 41 grid as the `dp` row:

- the DP's own greedy 25 torques (rolled out on the batched model) against the CLI's cold CEM
  (400 x 10, 40 elites) and the same CEM started from three means (0, +2, -2; best kept), all
  scored by that critic;
- whether the critic agrees with the DP: return + value of the greedy plan against V_0 at the start.

    cd docs/results/pendulum-terminal-dp
    OMP_NUM_THREADS=1 python cem_check.py > cem_check.txt
"""

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent.parent / "pendulum-planner-warm"))

from planner_variants import CEM  # noqa: E402

from cntrain.baselines.pendulum_control import DPController  # noqa: E402
from cntrain.tasks import pendulum  # noqa: E402

SEEDS = range(10_000, 10_100)


def main() -> None:
    torch.set_num_threads(1)
    dp = DPController()
    value = dp.terminal(175)
    critic = pendulum.make_critic(terminal=value)  # x: [E, 3], y: [P, E, 25] -> [P, E]
    obs = np.stack([gym.make("Pendulum-v1").reset(seed=s)[0] for s in SEEDS])
    x = torch.as_tensor(obs, dtype=torch.float64)
    th, w = pendulum.obs_to_state(x)
    greedy = critic(x, dp.greedy_plan(th, w, 25)[None])[0]  # the DP's greedy torques on the batched model
    v0 = torch.as_tensor(dp.value(obs, 0))
    cold = CEM(critic).search(x)[1]
    multi = torch.stack([cold, *(CEM(critic, mean=m).search(x)[1] for m in (2.0, -2.0))]).amax(0)
    print(f"V_0 at the start states (DP): mean {v0.mean():.2f}")
    print(f"critic of the DP's greedy 25 torques: mean {greedy.mean():.2f}; "
          f"|critic - V_0| at most {(greedy - v0).abs().max():.2f}")
    for name, got in (("cold CEM", cold), ("CEM from 3 means", multi)):
        short = greedy - got
        print(f"critic of the best plan of the {name}: mean {got.mean():.2f}; below the greedy plan by > 1 "
              f"on {int((short > 1).sum())} of 100 states "
              f"(by {short.mean():.2f} on average, at most {short.max():.2f})")


if __name__ == "__main__":
    main()
