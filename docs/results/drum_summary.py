"""Rows and totals of drum runs, from their results.json files.

    python docs/results/drum_summary.py docs/results/drum-quick-explore/s{0,1,2,3,4}
"""
import json
import sys

KS = ("theta1", "theta2", "theta3")
sims, reals, both = [], [], 0
for d in sys.argv[1:]:
    r = json.load(open(f"{d}/results.json"))
    rows, chosen = r["rows"], r["chosen"]
    sims += [rows[k]["sim"] for k in KS]
    reals += [rows[k]["real"] for k in KS]
    both += sum(rows[k]["sim"] >= 0.99 and rows[k]["real"] >= 0.9 for k in KS)
    print(f"| {d} | {' / '.join(format(rows[k]['sim'], '.3f') for k in KS)} | "
          f"{' / '.join(format(rows[k]['real'], '.3f') for k in KS)} | "
          f"{chosen}: {rows[chosen]['sim']:.3f} / {rows[chosen]['real']:.3f} | "
          f"{r['train_wall_s']:.0f} s / {r['wall_s']:.0f} s |")
n = len(sims)
print(f"{n} networks: sim {min(sims):.3f}-{max(sims):.3f} (mean {sum(sims) / n:.3f}, {sum(s >= 0.98 for s in sims)} "
      f">= 0.98, {sum(s >= 0.99 for s in sims)} >= 0.99); real {min(reals):.3f}-{max(reals):.3f} "
      f"(mean {sum(reals) / n:.3f}, {sum(x >= 0.9 for x in reals)} >= 0.90); both goals (sim >= 0.99, "
      f"real >= 0.90): {both}")
