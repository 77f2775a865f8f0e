"""Per-seed table of the rollout rows: python summary.py PREFIX (e.g. recipe, paper, ddpg)."""
import json
import sys
from pathlib import Path

import numpy as np

DP = -126.18  # the DP row on reset(seed=10000..10099), docs/pendulum.md
prefix = sys.argv[1]
base_runs = {"recipe": "../pendulum-energy/e100-s{}/results.json",
             "paper": "../pendulum-explore-k/pp4-s{}/results.json"}[prefix]
rows = []
def seed_of(p: Path) -> int:
    return int(p.name.split("-s")[1].split("-")[0])


for f in sorted(Path(".").glob(f"{prefix}-s*-100.json"), key=seed_of):
    s = seed_of(f)
    res = json.loads(Path(base_runs.format(s)).read_text())
    alone100 = res["rows_100"][res["chosen"]]["mean"]
    roll100 = json.loads(f.read_text())["mean"]
    p1000 = Path(f"{prefix}-s{s}-1000.json")
    roll1000 = json.loads(p1000.read_text())["mean"] if p1000.exists() else float("nan")
    pa = Path(f"{prefix}-s{s}-1000-alone.json")
    alone1000 = json.loads(pa.read_text())["mean"] if pa.exists() else float("nan")
    rows.append((s, alone100, roll100, roll100 / DP - 1, alone1000, roll1000))
print(f"| seed | {prefix} alone, 100 | inside RolloutPlanner (K 64, sigma 1.0), 100 | gap to DP (-126.18) "
      "| alone, first 1,000 | inside RolloutPlanner, first 1,000 |")
print("|---|---|---|---|---|---|")
for s, a, r, g, a1, r1 in rows:
    print(f"| {s} | {a:.2f} | {r:.2f} | {g:.1%} | {a1:.2f} | {r1:.2f} |")
m = np.array([r[1:] for r in rows])
print(f"| mean | {m[:, 0].mean():.2f} | {m[:, 1].mean():.2f} | {m[:, 1].mean() / DP - 1:.1%} | "
      f"{np.nanmean(m[:, 3]):.2f} | {np.nanmean(m[:, 4]):.2f} |")
n_in = int((m[:, 1] >= DP * 1.03).sum())
print(f"\nwithin 3% of DP (>= {DP * 1.03:.2f}) on the 100: {n_in} of {len(rows)} seeds")
