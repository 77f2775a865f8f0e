"""How the DP-value critic ranks a trained network's plans, against the plain 25-step return.

On 2,000 training-like states (uniform th, thdot in [-8, 8], a fixed seed), the quick recipe's
seed-0 network (`../pendulum-energy/e100-s0/policy.pt`): its plans scored by the 25-step return,
and by the return plus the DP value with 175 steps to go (`--terminal-value dp`), beside the DP's
V_0 (what the best plan would score); then 8 draws of the recipe's exploration noise (std 0.01,
0.1, 0.3 N m on every torque) per plan: how far the draws spread under each critic and how much
the best of 8 gains, which is what Eq. 1-3 then train the other networks toward.

    cd docs/results/pendulum-terminal-dp
    OMP_NUM_THREADS=1 python noise_check.py > noise_check.txt
"""

from pathlib import Path

import torch

from cntrain import load
from cntrain.baselines.pendulum_control import DPController
from cntrain.tasks import pendulum

POLICY = Path(__file__).parent.parent / "pendulum-energy" / "e100-s0" / "policy.pt"


def main() -> None:
    torch.set_num_threads(1)
    dp = DPController()
    critics = {
        "25-step return": pendulum.make_critic(),
        "return + DP value": pendulum.make_critic(terminal=dp.terminal(175)),
    }
    x = pendulum.sample_states(2000, torch.Generator().manual_seed(5), max_speed=8.0)  # [B, 3]
    with torch.no_grad():
        y = load(POLICY)(x)[None]  # [1, B, 25]
    th, w = pendulum.obs_to_state(x.double())
    print(f"DP V_0 at these states: mean {dp._interp(dp.values[0], th, w).mean():.2f}")
    for name, critic in critics.items():
        print(f"{name}: the network's plans score {critic(x, y).mean():.2f} on average")
    gen = torch.Generator().manual_seed(0)
    for sigma in (0.01, 0.1, 0.3):
        draws = (y + sigma * torch.randn(8, *y.shape[1:], generator=gen)).clamp(-2, 2)  # [8, B, 25]
        for name, critic in critics.items():
            c, c0 = critic(x, draws), critic(x, y)[0]
            print(f"  noise {sigma:g}, {name}: std over 8 draws {c.std(0).mean():.2f}, "
                  f"best of 8 above the plan by {(c.amax(0) - c0).mean():.2f}")


if __name__ == "__main__":
    main()
