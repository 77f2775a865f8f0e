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

import gymnasium as gym
import numpy as np
import torch

from cntrain.baselines.pendulum_control import DPController
from cntrain.tasks import pendulum

SEEDS = range(10_000, 10_100)


def cem_plans(critic, x: torch.Tensor, mu0: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The CLI's CEM (400 x 10, 40 elites, best sequence kept) from the constant mean ``mu0``
    (std 2 from 0, 1 from +-2): plans ``[E, 25]`` and their critic values ``[E]``."""
    gen = torch.Generator().manual_seed(0)
    e = x.shape[0]
    mu = torch.full((e, 25), mu0, dtype=torch.float64)
    sigma = torch.full_like(mu, 2.0 if mu0 == 0 else 1.0)
    best, rows = mu.clone(), torch.arange(e)
    best_ret = critic(x, best[None])[0]
    for _ in range(10):
        seqs = (mu + sigma * torch.randn(400, e, 25, generator=gen, dtype=torch.float64)).clamp(-2, 2)
        ret = critic(x, seqs)  # [400, E]
        top = ret.topk(40, dim=0)
        elite = seqs[top.indices, rows]
        mu, sigma = elite.mean(0), elite.std(0) + 1e-3
        better = top.values[0] > best_ret
        best[better] = elite[0][better]
        best_ret = torch.where(better, top.values[0], best_ret)
    return best, best_ret


def main() -> None:
    torch.set_num_threads(1)
    dp = DPController()
    value = dp.terminal(175)
    critic = pendulum.make_critic(terminal=value)  # x: [E, 3], y: [P, E, 25] -> [P, E]
    obs = np.stack([gym.make("Pendulum-v1").reset(seed=s)[0] for s in SEEDS])
    x = torch.as_tensor(obs, dtype=torch.float64)
    th, w = pendulum.obs_to_state(x)
    plan = []
    for k in range(25):  # the DP's greedy torques, step by step on the batched model
        u = dp.torques[dp._q(th, w, dp.values[k + 1]).argmax(-1)]
        plan.append(u)
        th, w, _ = pendulum.step(th, w, u)
    greedy = critic(x, torch.stack(plan, -1)[None])[0]
    v0 = torch.as_tensor(dp.value(obs, 0))
    cold = cem_plans(critic, x, 0.0)[1]
    multi = torch.stack([cold, cem_plans(critic, x, 2.0)[1], cem_plans(critic, x, -2.0)[1]]).amax(0)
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
