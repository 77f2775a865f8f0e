"""Per-seed table of the `--explore-samples` runs in this folder and the `--terminal-value energy`
runs in `../pendulum-energy/` (chosen network, 100 real episodes from reset(seed=10000..10099);
10,000 episodes where the run scored them).

    python docs/results/pendulum-explore-k/summary.py
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).parent
DDPG = -133.39  # README, pendulum table: 100 episodes, the same states
QUICK, PAPER = -135.89, -137.15  # planner25 of the quick and the paper run (README)

ENERGY = HERE.parent / "pendulum-energy"
VARIANTS = [  # (folder, run prefix, label, planner25 of that budget)
    (HERE, "k1", "K = 1 (`--explore-sigma 0.3` alone), 40k steps", QUICK),
    (HERE, "k4", "K = 4, 40k steps", QUICK),
    (HERE, "k4m24", "K = 4, 24k steps", QUICK),
    (HERE, "k8", "K = 8, 40k steps", QUICK),
    (HERE, "pp1", "paper budget (60k), K = 1", PAPER),
    (HERE, "pp4", "paper budget (60k), K = 4", PAPER),
    (ENERGY, "e1", "K = 4 in 24k + `--terminal-value energy --terminal-weight 1`", QUICK),
    (ENERGY, "e3", "K = 4 in 24k + `--terminal-value energy --terminal-weight 3`", QUICK),
    (ENERGY, "e10", "K = 4 in 24k + `--terminal-value energy --terminal-weight 10`", QUICK),
    (ENERGY, "e30", "K = 4 in 24k + `--terminal-value energy --terminal-weight 30`", QUICK),
    (ENERGY, "e100", "K = 4 in 24k + `--terminal-value energy --terminal-weight 100` (the recipe)", QUICK),
    (ENERGY, "e300", "K = 4 in 24k + `--terminal-value energy --terminal-weight 300`", QUICK),
    (ENERGY, "k8e100", "K = 8 in 24k + `--terminal-value energy --terminal-weight 100`", QUICK),
    (ENERGY, "p4e100", "paper budget (60k), K = 4 + `--terminal-value energy --terminal-weight 100`", PAPER),
    (ENERGY, "et1", "the quick recipe + `--energy-target 1`", QUICK),
    (ENERGY, "et3", "the quick recipe + `--energy-target 3`", QUICK),
    (ENERGY, "w64", "the quick recipe + `--hidden 64 64 64`", QUICK),
    (ENERGY, "visited", "the quick recipe + `--train-states visited`", QUICK),
    (ENERGY, "reset", "the quick recipe + `--train-states reset`", QUICK),
]


def row(folder: Path) -> tuple[float, str, float | None, float]:
    r = json.loads((folder / "results.json").read_text())
    chosen = r["chosen"]
    big = r["rows"].get(chosen, {})
    many = big["mean"] if big.get("episodes", 0) > 100 else None
    if (folder / "eval-10000.json").is_file():  # `cntrain eval pendulum` of the kept policy.pt
        many = json.loads((folder / "eval-10000.json").read_text())["mean"]
    nets = " / ".join(f"{r['rows_100'][f'theta{i}']['mean']:.2f}" for i in (1, 2, 3))
    return r["rows_100"][chosen]["mean"], nets, many, r["train_wall_s"]["cnt"]


def main() -> None:
    for folder_of_runs, prefix, label, planner in VARIANTS:
        runs = sorted(folder_of_runs.glob(f"{prefix}-s*"), key=lambda p: int(p.name.rsplit("-s", 1)[1]))
        if not runs:
            continue
        print(f"\n{label} (`{folder_of_runs.name}/{prefix}-sN/`)\n")
        print("| seed | chosen, 100 episodes | all three | chosen, 10,000 episodes | CNT training (s) |")
        print("|---|---|---|---|---|")
        means = []
        for folder in runs:
            mean, nets, many, train = row(folder)
            means.append(mean)
            many_s = f"{many:.2f}" if many is not None else ""
            print(f"| {folder.name.rsplit('-s', 1)[1]} | {mean:.2f} | {nets} | {many_s} | {train:.0f} |")
        avg = sum(means) / len(means)
        many_all = [row(f)[2] for f in runs]
        if all(m is not None for m in many_all):
            print(f"\nmean chosen over 10,000 episodes {sum(many_all) / len(many_all):.2f}")  # type: ignore[arg-type]
        print(f"\nmean chosen {avg:.2f} over {len(means)} seeds; above DDPG ({DDPG}): "
              f"{sum(m > DDPG for m in means)}; within 2% of planner25 ({planner}): "
              f"{sum(m >= planner * 1.02 for m in means)} of {len(means)}")


if __name__ == "__main__":
    main()
