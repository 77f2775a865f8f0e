"""Per-seed table of drum runs against issue 5's goals (sim >= 0.99 and real >= 0.90).

    python docs/results/drum-selection/goals.py RUN_DIR_OR_FOLDER ...

Reads each folder's results.json (a run's --out, or its copy here) and prints one Markdown row
per run: the seed, each network's sim / real cosine (the chosen one, the paper's seeded random
pick, in bold), which of them meet both goals, and totals over all the runs given.
"""

import json
import sys
from pathlib import Path

SIM_GOAL, REAL_GOAL = 0.99, 0.90


def meets(row: dict) -> bool:
    return row["sim"] >= SIM_GOAL and row["real"] >= REAL_GOAL


def main(args: list[str]) -> None:
    print("| run | seed | rebound penalty | aim (ms) | theta_1 sim / real | theta_2 | theta_3 | chosen | "
          "chosen meets both | networks meeting both |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    n_runs = n_chosen = n_nets = n_total = 0
    for arg in args:
        res = json.loads((Path(arg) / "results.json").read_text())
        rows, chosen, cfg = res["rows"], res["chosen"], res["config"]
        nets = [k for k in rows if k.startswith("theta")]
        cells = []
        for k in nets:
            cell = f"{rows[k]['sim']:.4f} / {rows[k]['real']:.4f}"
            cells.append(f"**{cell}**" if k == chosen else cell)
        ok = [k for k in nets if meets(rows[k])]
        n_runs += 1
        n_chosen += meets(rows[chosen])
        n_nets += len(ok)
        n_total += len(nets)
        print(f"| {Path(arg).name} | {cfg['seed']} | {cfg['rebound_penalty']} | {cfg.get('aim_ms', 0.0):g} | "
              + " | ".join(cells)
              + f" | {chosen} | {'yes' if meets(rows[chosen]) else 'no'} | {len(ok)} of {len(nets)} |")
    print(f"\nchosen network meets both goals on {n_chosen} of {n_runs} runs; "
          f"{n_nets} of {n_total} networks meet both")


if __name__ == "__main__":
    main(sys.argv[1:])
