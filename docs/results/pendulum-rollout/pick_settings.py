"""Pick the rollout algorithm's settings (RolloutPlanner: candidates K, noise sigma) by *simulated
validation* episodes only: for each quick-recipe run's chosen network (../pendulum-energy/e100-sN/,
N = 0..11) the run's own 500 validation starts (reset_states(500, seed 2_000_003 + N), the states its
training selected networks on, never the evaluation seeds) are flown in the batched model, 25 planned /
5 applied, alone and inside RolloutPlanner for every (K, sigma) of the grid.  Prints the mean
validation return per setting; the best mean is the setting used on the evaluation states.

    cd docs/results/pendulum-rollout
    OMP_NUM_THREADS=1 python pick_settings.py > pick_settings.txt
    # the second grid, past the first one's corner, on seeds 0-5 (COMMANDS.md):
    OMP_NUM_THREADS=1 python pick_settings.py 6 64:1.0,64:1.5,64:2.0,256:1.0,256:1.5 > pick_settings2.txt
"""

import json
import sys
import time

import numpy as np
import torch

from cntrain.baselines.pendulum_control import RolloutPlanner
from cntrain.core.checkpoint import read_checkpoint
from cntrain.tasks import pendulum

SEEDS = range(int(sys.argv[1]) if len(sys.argv) > 1 else 12)
GRID = ([(int(k), float(s)) for k, s in (g.split(":") for g in sys.argv[2].split(","))] if len(sys.argv) > 2
        else [(k, s) for k in (4, 16, 64) for s in (0.3, 0.6, 1.0)])


def chosen_network(seed: int) -> torch.nn.Module:
    run = f"../pendulum-energy/e100-s{seed}"
    chosen = json.load(open(f"{run}/results.json"))["chosen"]
    return read_checkpoint(f"{run}/policy.pt")["networks"][int(chosen[-1]) - 1].eval()


def main() -> None:
    torch.set_num_threads(1)
    table: dict[str, list[float]] = {"alone": []} | {f"K={k} sigma={s}": [] for k, s in GRID}
    t0 = time.perf_counter()
    for seed in SEEDS:
        base = pendulum.network_planner(chosen_network(seed))
        x0 = pendulum.reset_states(500, torch.Generator().manual_seed(2_000_003 + seed))
        table["alone"].append(float(pendulum.simulate_planner(base, x0).mean()))
        for k, s in GRID:
            planner = RolloutPlanner(base, candidates=k, sigma=s, seed=seed)
            table[f"K={k} sigma={s}"].append(float(pendulum.simulate_planner(planner, x0).mean()))
        print(f"seed {seed}: " + ", ".join(f"{n} {v[-1]:.2f}" for n, v in table.items()), flush=True)
    print(f"\nmean validation return over seeds {SEEDS.start}-{SEEDS.stop - 1} "
          "(500 simulated episodes each):")
    for name, v in table.items():
        print(f"  {name:16s} {np.mean(v):9.2f}")
    best = max(GRID, key=lambda g: np.mean(table[f"K={g[0]} sigma={g[1]}"]))
    print(f"picked: K={best[0]} sigma={best[1]}  ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
