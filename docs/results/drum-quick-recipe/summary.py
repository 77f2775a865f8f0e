"""Per-seed table of quick-budget drum runs against issue 5's goals.

    python docs/results/drum-quick-recipe/summary.py RUN_DIR ...

Reads each folder's results.json (a run's --out, or its copy here) and, where present, time.txt
(GNU time's output for the whole process) and prints one Markdown row per run: seed, steps,
training and process wall time, each network's sim / real cosine (the chosen one in bold), the
quick goal (sim >= 0.8 within 3 minutes) and the full goals (sim >= 0.99, real >= 0.90, from
drum-selection/goals.py), then totals over the runs given.
"""

import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "drum-selection"))
from goals import meets  # noqa: E402

QUICK_SIM, QUICK_S = 0.8, 180.0


def process_s(folder: Path) -> float | None:
    """Elapsed seconds of the whole process from GNU time's ``time.txt`` (m:ss.cc), if kept."""
    f = folder / "time.txt"
    m = re.search(r"(\d+):(\d+\.\d+)elapsed", f.read_text()) if f.is_file() else None
    return 60 * int(m.group(1)) + float(m.group(2)) if m else None


def main(args: list[str]) -> None:
    print("| seed | steps | training (s) | process (s) | theta_1 sim / real | theta_2 | theta_3 | chosen | "
          "quick goal (every network sim >= 0.8, <= 180 s) | chosen meets both full goals | "
          "networks meeting both |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    runs = quick = chosen_ok = nets_ok = nets = 0
    sims: list[float] = []
    reals: list[float] = []
    for arg in args:
        folder = Path(arg)
        res = json.loads((folder / "results.json").read_text())
        rows, chosen = res["rows"], res["chosen"]
        keys = [k for k in rows if k.startswith("theta")]
        cells = [(f"**{rows[k]['sim']:.4f} / {rows[k]['real']:.4f}**" if k == chosen
                  else f"{rows[k]['sim']:.4f} / {rows[k]['real']:.4f}") for k in keys]
        wall = process_s(folder)
        in_time = wall is not None and wall <= QUICK_S
        q = all(rows[k]["sim"] >= QUICK_SIM for k in keys) and in_time
        ok = [k for k in keys if meets(rows[k])]
        runs, quick, chosen_ok = runs + 1, quick + q, chosen_ok + meets(rows[chosen])
        nets_ok, nets = nets_ok + len(ok), nets + len(keys)
        sims += [rows[k]["sim"] for k in keys]
        reals += [rows[k]["real"] for k in keys]
        print(f"| {res['config']['seed']} | {res['steps']} | {res['train_wall_s']:.0f} | "
              f"{'—' if wall is None else f'{wall:.0f}'} | " + " | ".join(cells)
              + f" | {chosen} | {'yes' if q else 'no'} | {'yes' if meets(rows[chosen]) else 'no'} | "
              f"{len(ok)} of {len(keys)} |")
    print(f"\nquick goal met on {quick} of {runs} runs (sim of the {nets} networks: {min(sims):.4f}-"
          f"{max(sims):.4f}, mean {sum(sims) / len(sims):.4f}); chosen network meets both full goals on "
          f"{chosen_ok} of {runs}; {nets_ok} of {nets} networks meet both")
    print(f"sim >= 0.99: {sum(v >= 0.99 for v in sims)} of {nets} networks; real >= 0.90: "
          f"{sum(v >= 0.90 for v in reals)} of {nets} (real {min(reals):.4f}-{max(reals):.4f}, "
          f"mean {sum(reals) / len(reals):.4f})")


if __name__ == "__main__":
    main(sys.argv[1:])
