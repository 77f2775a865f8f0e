"""Why CNT does not climb the DP-value critic even with short plans: on 2,000 training states
(th ~ U(-pi, pi), thdot ~ U(-8, 8), seed 0), the critic of `--horizon H --terminal-value dp
--terminal-steps-to-go 200-H` (H-step return + the 300 x 301 grid's optimal value with 200 - H
steps to go) scored for the run's chosen network, for the DP's own greedy H torques rolled out on
the batched model, and for the best of 4 draws of the recipe's noise (std 0.3 N m) around the
network's plan; plus how far the network's torques are from the DP's, and how saturated its
`2 tanh` output layer is.

    cd docs/results/pendulum-terminal-dp
    OMP_NUM_THREADS=1 python short_dp_check.py h5-s0/checkpoints/policy.pt 5 h10-s0/checkpoints/policy.pt 10 > short_dp_check.txt
"""

import sys

import torch

import cntrain
from cntrain.baselines.pendulum_control import DPController
from cntrain.tasks import pendulum


def main(args: list[str]) -> None:
    dp = DPController()
    x = pendulum.sample_states(2000, torch.Generator().manual_seed(0)).double()  # [B, 3]
    for ck, h in zip(args[::2], map(int, args[1::2])):
        net = cntrain.load(ck)
        critic = pendulum.make_critic(terminal=dp.terminal(200 - h))
        with torch.no_grad():
            y = net(x.float()).double()  # [B, H]
            pre = x.float()
            for m in list(net)[:-2]:  # up to the Tanh, Affine(2) of the output layer
                pre = m(pre)
        y_dp = dp.greedy_plan(*pendulum.obs_to_state(x), h)  # the DP's greedy H torques
        c_net, c_dp = critic(x, y[None])[0], critic(x, y_dp[None])[0]
        gen = torch.Generator().manual_seed(1)
        draws = [critic(x, (y + 0.3 * torch.randn(y.shape, generator=gen, dtype=torch.float64))[None])[0]
                 for _ in range(4)]
        best = torch.stack(draws).amax(0)
        print(f"H = {h} ({ck}): critic of the network's plans {c_net.mean():.2f}, of the DP's greedy "
              f"torques {c_dp.mean():.2f} (network above on {100 * (c_net > c_dp).float().mean():.1f}% of "
              f"states); best of 4 noise draws {best.mean():.2f} ({(best - c_net).mean():+.2f}); mean "
              f"|network - DP torque| {(y - y_dp).abs().mean():.2f} N m; pre-tanh |h| median "
              f"{pre.abs().median():.2f}, {100 * (pre.abs() > 3).float().mean():.0f}% above 3")


if __name__ == "__main__":
    main(sys.argv[1:])
