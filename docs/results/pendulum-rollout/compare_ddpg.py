"""DDPG and the CNT recipe, each alone and inside RolloutPlanner, on seeds 6-11 (the DDPG models of
../pendulum-energy/ddpg-s6..11, retrained with --sb3-dir), 100 episodes of reset(seed=10000..10099):
K 64, sigma 1.0 (the first pick) on all six seeds; K 256, sigma 1.5 (the default) where it was run
(ddpg-k256-sN-100.json: seeds 6 and 10).   python compare_ddpg.py > compare_ddpg.txt"""
import json
import os

import numpy as np


def mean(path: str) -> float:
    return float(json.load(open(path))["mean"])


rows = []
for s in range(6, 12):
    ddpg = json.load(open(f"../pendulum-energy/ddpg-s{s}/results.json"))["rows_100"]["ddpg"]["mean"]
    run = json.load(open(f"../pendulum-energy/e100-s{s}/results.json"))
    cnt = run["rows_100"][run["chosen"]]["mean"]
    rows.append((s, ddpg, mean(f"ddpg-s{s}-100.json"), cnt, mean(f"recipe-s{s}-100.json")))


def table(title: str, rows: list[tuple[int, float, float, float, float]]) -> None:
    """One Markdown table: a row per seed (DDPG alone, inside; CNT alone, inside) and their mean."""
    print(f"{title}\n")
    print("| seed | DDPG alone | DDPG inside RolloutPlanner | CNT recipe alone | "
          "CNT recipe inside RolloutPlanner |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | " + " | ".join(f"{v:.2f}" for v in r[1:]) + " |")
    means = np.array([r[1:] for r in rows]).mean(0)
    print("| mean | " + " | ".join(f"{v:.2f}" for v in means) + " |")


table("K 64, sigma 1.0", rows)
k256 = [
    (r[0], r[1], mean(f"ddpg-k256-s{r[0]}-100.json"), r[3], mean(f"recipe2-s{r[0]}-100.json"))
    for r in rows
    if os.path.exists(f"ddpg-k256-s{r[0]}-100.json")
]
print()
table("K 256, sigma 1.5 (the seeds run)", k256)
