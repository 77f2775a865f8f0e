"""Print the per-seed table of the pendulum exploration-noise runs in this folder.

Run from the repository root: `python docs/results/pendulum-explore/summary.py`.
Reads each run's results.json (100 real episodes, reset(seed=10000..10099)) and, where
present, its eval-10000.json (`cntrain eval pendulum ... --episodes 10000`).
"""

import json
from pathlib import Path

HERE = Path(__file__).parent
print("| run | budget | sigma | batch | horizon | seed | theta_1 / theta_2 / theta_3 | chosen"
      " | chosen's validation return | training s | chosen, 10,000 episodes |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for run in sorted(p for p in HERE.iterdir() if (p / "results.json").exists()):
    r = json.loads((run / "results.json").read_text())
    c = r["config"]
    rows = r.get("rows_100", r["rows"])
    means = " / ".join(f"{rows[k]['mean']:.2f}" for k in ("theta1", "theta2", "theta3"))
    k = int(r["chosen"][-1]) - 1
    val = r["selection"]["kept_sim_return"][k]
    ev = run / "eval-10000.json"
    ten = f"{json.loads(ev.read_text())['mean']:.2f}" if ev.exists() else "—"
    print(f"| {run.name} | {r['budget']} | {c['explore_sigma']} | {c['batch_size']} | {c['horizon']} "
          f"| {c['seed']} | {means} | {r['chosen']} "
          f"({rows[r['chosen']]['mean']:.2f}) | {val:.1f} | {r['train_wall_s']['cnt']:.0f} | {ten} |")
