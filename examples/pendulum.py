"""CNT on the inverted pendulum (paper Section 4.3), written as a user's own task.

The policy maps a state (cos th, sin th, thdot) to the next 25 torques, bounded to
[-2, 2] by a tanh output layer scaled by 2 (Eq. 1-3 act on those bounded torques).
The critic is the 25-step return under the batched dynamics of
`cntrain.tasks.pendulum`. In gymnasium's Pendulum-v1 the policy plans 25 torques,
applies the first 5, reads the state again (paper Figure 6), for 200-step episodes.

Run: .venv/bin/python examples/pendulum.py [steps]
"""

import sys

import numpy as np
import torch
from torch import nn

import cntrain
from cntrain.tasks import pendulum


def make_policy() -> nn.Module:
    return pendulum.make_policy(hidden=(30, 30, 30), horizon=25)  # ... -> 2 * tanh: torques in [-2, 2]


def episode_return(policy: nn.Module, seed: int, apply: int = 5) -> float:
    """One 200-step episode in gymnasium's Pendulum-v1 from reset(seed), re-planning every ``apply``."""
    return float(pendulum.run_episodes(pendulum.network_planner(policy), [seed], apply=apply)[0][0])


def train(steps: int) -> cntrain.FitResult:
    """CNT with the bounded-torque policy and a cosine learning-rate decay."""
    trainer = cntrain.CollaborativeTrainer(make_policy, pendulum.make_critic(), lr=1e-3, batch_size=256,
                                           lr_schedule="cosine", lr_final=5e-5, seed=0)
    x_val = pendulum.sample_states(2000, torch.Generator().manual_seed(1))
    return trainer.fit(pendulum.sample_states, max_steps=steps, val_inputs=x_val,
                       eval_every=max(1, steps // 20), patience=None)


def main(steps: int = 60_000) -> list[float]:
    result = train(steps)
    means = []
    for i, net in enumerate(result.networks):
        returns = [episode_return(net, seed) for seed in range(10_000, 10_100)]
        means.append(float(np.mean(returns)))
        print(f"theta{i + 1}: mean 25-step critic {result.best_val[i]:.1f}, "
              f"100 episodes (reset seeds 10000-10099): mean return {means[-1]:.1f}")
    print(f"{result.steps} steps in {result.wall_s:.0f} s")
    return means


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 60_000)
