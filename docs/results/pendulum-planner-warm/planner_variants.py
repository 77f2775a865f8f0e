"""Where the 25/5 planner loses to DP, and two planner-side ideas for closing it (beyond the paper).

    cd docs/results/pendulum-planner-warm
    OMP_NUM_THREADS=1 python planner_variants.py > planner_variants.txt

All on gymnasium's Pendulum-v1 from reset(seed=10000..10099), 200 steps, the CLI's cold CEM
(400 samples, 40 elites, 10 iterations, seed 0, best sequence applied):

1. per episode, cold planner25 against the DP optimum (300 x 301 grid, 41 torques): where the gap is;
2. planner25 scoring plans by the 25-step return plus an energy terminal value, with
   E = thdot^2 / 2 + 15 (cos th - 1), conserved by the unforced dynamics (thdot' = 15 sin th,
   g = 10, m = l = 1), 0 upright at rest, -30 hanging at rest:
   abs: -w |E|, deficit: -w max(0, -E), sq: -w E^2 / 30;
3. action repeat: H planned torques each held for `rep` steps, so 25 decision variables see 50 steps.
"""

import math

import numpy as np
import torch

from cntrain.baselines.pendulum_control import DPController
from cntrain.tasks import pendulum

SEEDS = list(range(10000, 10100))


energy = pendulum.energy  # E = thdot^2 / 2 + 15 (cos th - 1) for gymnasium's constants


TERMINALS = {
    "abs": lambda w: lambda th, thdot: -w * energy(th, thdot).abs(),
    "deficit": lambda w: lambda th, thdot: -w * (-energy(th, thdot)).clamp(min=0),
    "sq": lambda w: lambda th, thdot: -w * energy(th, thdot).square() / 30.0,
}


class CEM:
    """The CLI's cold CEMPlanner, with a pluggable critic and held torques; ``mean`` starts the search
    from that constant torque instead of 0 (with std 1 instead of 2; ../pendulum-terminal-dp/)."""

    def __init__(self, critic, horizon: int = 25, rep: int = 1, mean: float = 0.0) -> None:
        self.critic, self.h, self.rep, self.mean = critic, horizon, rep, mean

    def search(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x: [E, 3]`` (float64) -> the best sequences found ``[E, H * rep]`` and their scores ``[E]``."""
        gen = torch.Generator().manual_seed(0)
        e = x.shape[0]
        mu = torch.full((e, self.h), self.mean, dtype=torch.float64)
        sigma = torch.full_like(mu, 2.0 if self.mean == 0 else 1.0)
        best, best_ret, rows = mu.clone(), torch.full((e,), -math.inf, dtype=torch.float64), torch.arange(e)
        for _ in range(10):
            seqs = (mu + sigma * torch.randn(400, e, self.h, generator=gen, dtype=torch.float64)).clamp(-2, 2)
            ret = self.critic(x, seqs.repeat_interleave(self.rep, -1))  # [400, E]
            top = ret.topk(40, dim=0)
            elite = seqs[top.indices, rows]
            mu, sigma = elite.mean(0), elite.std(0) + 1e-3
            better = top.values[0] > best_ret
            best[better] = elite[0][better]
            best_ret = torch.where(better, top.values[0], best_ret)
        return best.repeat_interleave(self.rep, -1), best_ret

    def __call__(self, obs: np.ndarray, t: int = 0) -> np.ndarray:
        return self.search(torch.as_tensor(obs, dtype=torch.float64))[0].float().numpy()


plain = pendulum.make_critic()


def swing_up(theta: np.ndarray) -> tuple[int, int]:
    """(first step with |th| < 0.3, reversals of the swing before it) of one episode's th(t)."""
    near = np.nonzero(np.abs(np.angle(np.exp(1j * theta))) < 0.3)[0]
    top = int(near[0]) if len(near) else len(theta)
    speed = np.diff(np.unwrap(theta[:top]))
    return top, int(np.sum(np.diff(np.sign(speed)) != 0))


def main() -> None:
    rd, thd = pendulum.run_episodes(DPController(), SEEDS, apply=1, record_theta=True)
    rp, thp = pendulum.run_episodes(CEM(plain), SEEDS, record_theta=True)
    gap = rp - rd
    order = np.argsort(gap)
    print(f"1. DP {rd.mean():.2f}, planner25 {rp.mean():.2f}, gap {gap.mean():.2f} per episode")
    for k in (5, 10, 20):
        print(f"   worst {k} episodes hold {gap[order[:k]].sum() / gap.sum():.0%} of the gap")
    print("   the 10 worst: episode, planner25, DP, th0; step at the top (|th| < 0.3) and swing reversals"
          " before it, planner25 / DP")
    for i in order[:10]:
        (tp, sp), (td, sd) = swing_up(thp[i]), swing_up(thd[i])
        print(f"   {SEEDS[i]} {rp[i]:8.2f} {rd[i]:8.2f} {thd[i, 0]:+.2f}  "
              f"top {tp} / {td}, reversals {sp} / {sd}")
    print("2. energy terminal value (kind:w): mean over 100")
    for kind, w in [("abs", 1.0), ("abs", 3.0), ("abs", 10.0), ("deficit", 3.0), ("sq", 3.0)]:
        r, _ = pendulum.run_episodes(CEM(pendulum.make_critic(terminal=TERMINALS[kind](w))), SEEDS)
        print(f"   {kind}:{w:g} {r.mean():.2f}")
    print("3. action repeat (H x rep, apply): mean over 100")
    for h, rep, apply in [(25, 2, 5), (25, 2, 10), (20, 3, 5)]:
        r, _ = pendulum.run_episodes(CEM(plain, h, rep), SEEDS, apply=apply)
        print(f"   {h} x {rep}, apply {apply}: {r.mean():.2f}")


if __name__ == "__main__":
    main()
