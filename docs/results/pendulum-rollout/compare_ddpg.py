"""DDPG and the CNT recipe, each alone and inside RolloutPlanner (K 64, sigma 1.0, the first pick), on
seeds 6-11 (the DDPG models kept from ../pendulum-energy/ddpg-s6..11), 100 episodes of
reset(seed=10000..10099):  python compare_ddpg.py > compare_ddpg.txt"""
import json

import numpy as np

rows = []
for s in range(6, 12):
    ddpg = json.load(open(f"../pendulum-energy/ddpg-s{s}/results.json"))["rows_100"]["ddpg"]["mean"]
    ddpg_r = json.load(open(f"ddpg-s{s}-100.json"))["mean"]
    run = json.load(open(f"../pendulum-energy/e100-s{s}/results.json"))
    cnt = run["rows_100"][run["chosen"]]["mean"]
    cnt_r = json.load(open(f"recipe-s{s}-100.json"))["mean"]
    rows.append((s, ddpg, ddpg_r, cnt, cnt_r))
m = np.array([r[1:] for r in rows])
print("| seed | DDPG alone | DDPG inside RolloutPlanner | CNT recipe alone | "
      "CNT recipe inside RolloutPlanner |")
print("|---|---|---|---|---|")
for r in rows:
    print(f"| {r[0]} | " + " | ".join(f"{v:.2f}" for v in r[1:]) + " |")
print("| mean | " + " | ".join(f"{v:.2f}" for v in m.mean(0)) + " |")
