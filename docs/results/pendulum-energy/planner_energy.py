"""The true-model planner (the CLI's cold CEM, 25 planned / 5 applied) scoring plans by the
25-step return plus W x the energy-deficit terminal value CNT's quick recipe now trains with
(`--terminal-value energy`), on the 100 real episodes of reset(seed=10000..10099): what the
shaped critic is worth to a near-perfect optimiser, beside what it is worth to CNT.

    cd docs/results/pendulum-energy
    OMP_NUM_THREADS=1 python planner_energy.py > planner_energy.txt
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent.parent / "pendulum-planner-warm"))

from planner_variants import CEM, SEEDS  # noqa: E402

from cntrain.tasks import pendulum  # noqa: E402


def main() -> None:
    deficit = pendulum.energy_deficit_value()
    for w in (0.0, 3.0, 30.0, 100.0):
        critic = pendulum.make_critic(terminal=(lambda th, thdot, w=w: w * deficit(th, thdot)) if w else None)
        returns, _ = pendulum.run_episodes(CEM(critic), SEEDS)
        print(f"W = {w:g}: planner25 mean over 100 episodes {returns.mean():.2f}")


if __name__ == "__main__":
    main()
