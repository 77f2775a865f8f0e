"""Why a terminal value breaks CNT's pulls on the pendulum (README, "Inverted pendulum", ablation).

For the three networks of a trained quick-budget run it scores 4,000 uniform training states
with three critics -- the paper's 25-step return, plus the base controller's 175-step
closed-loop return from the plan's end state (rollout), plus an MLP fitted to that return
(learned) -- and prints, per critic: the networks' mean score, the mean score of their Eq. 2-3
targets, and how much the score changes when every plan is nudged by 0.01 N m of noise.
A target that scores far above its own network while the networks differ by ~0.01 N m
means the ranking reflects the critic's roughness at that scale, not a direction that
generalises; CNT then drifts (the fine-tunes in the ablation lose 10-1,200 points).

    .venv/bin/python docs/results/pendulum-terminal/diagnose.py docs/results/pendulum-seeds/s2
"""

import sys

import torch

from cntrain.core.checkpoint import load, read_checkpoint
from cntrain.core.ensemble import StackedEnsemble
from cntrain.core.ranking import cnt_targets
from cntrain.tasks import pendulum as task

torch.set_num_threads(1)
run = sys.argv[1]
base = load(f"{run}/policy.pt")
ens = StackedEnsemble(lambda: task.make_policy(), 3)
ens.load_state_dict(read_checkpoint(f"{run}/cnt.pt")["ensemble"])
learned, fit = task.fit_value(base, 175)
critics = {
    "25-step return (paper)": task.make_critic(),
    "+ rollout value (175 steps)": task.make_critic(terminal=task.rollout_value(base, 175)),
    "+ learned value": task.make_critic(terminal=learned),
}
x = task.sample_states(4000, torch.Generator().manual_seed(9))
gen = torch.Generator().manual_seed(1)
with torch.no_grad():
    y = ens(x)  # [3, 4000, 25]
    noise = 0.01 * torch.randn(y.shape, generator=gen)
    print(f"networks' mean absolute difference from their mean: {(y - y.mean(0)).abs().mean():.4f} N m")
    print(f"learned value fit: {fit}")
    print("| critic | networks' mean score | their targets' mean score "
          "| change from 0.01 N m noise (mean abs) |")
    print("|---|---|---|---|")
    for name, critic in critics.items():
        s = critic(x, y)
        t, _ = cnt_targets(y, s)
        jitter = (critic(x, (y + noise).clamp(-2, 2)) - s).abs().mean()
        print(f"| {name} | {s.mean():.2f} | {critic(x, t).mean():.2f} | {jitter:.3f} |")
