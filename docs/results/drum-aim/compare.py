"""Paired comparison of two drum recipes on the same seeds, against issue 5's goals.

    python docs/results/drum-aim/compare.py BASE_PATTERN OTHER_PATTERN SEED ...

Each pattern is a folder with ``{}`` for the seed (e.g. ``docs/results/drum-selection/rb0.5-s{}``);
each folder holds a run's results.json.  Prints a Markdown row per seed and recipe: every
network's sim / real cosine and the mean ms within its 10 ms bin at which its simulated onsets
land (0-9; `phase`), the chosen network (the paper's seeded random pick) in bold, whether it and
the best-validated network (``--selection best``: the highest kept validation cosine, from the
run's curves) meet both goals, then totals per recipe (with the simulated stray onsets that
fall in the bin just before / after a missed target).
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "drum-selection"))
from goals import REAL_GOAL, SIM_GOAL, meets  # noqa: E402  (the goal check, in one place)

NETS = ("theta1", "theta2", "theta3")


def mean_phase(row: dict) -> float:
    hist = row["sim_breakdown"]["phase"]
    return sum(i * n for i, n in enumerate(hist)) / sum(hist)


patterns, seeds = sys.argv[1:3], [int(s) for s in sys.argv[3:]]
totals = {p: {"runs": 0, "chosen": 0, "best": 0, "nets": 0, "sims": [], "reals": [], "phases": [],
                  "early": 0, "late": 0} for p in patterns}
print("| seed | recipe | theta_1 sim / real / phase | theta_2 | theta_3 | chosen meets both | "
      "best pick meets both | networks meeting both |")
print("|---|---|---|---|---|---|---|---|")
for seed in seeds:
    for p in patterns:
        path = Path(p.format(seed)) / "results.json"
        if not path.exists():
            continue
        res = json.loads(path.read_text())
        rows, chosen, t = res["rows"], res["chosen"], totals[p]
        cells = []
        for k in NETS:
            cell = f"{rows[k]['sim']:.4f} / {rows[k]['real']:.3f} / {mean_phase(rows[k]):.2f}"
            cells.append(f"**{cell}**" if k == chosen else cell)
            t["sims"].append(rows[k]["sim"])
            t["reals"].append(rows[k]["real"])
            t["phases"].append(mean_phase(rows[k]))
            t["early"] += rows[k]["sim_breakdown"]["early"]
            t["late"] += rows[k]["sim_breakdown"]["late"]
        ok = sum(meets(rows[k]) for k in NETS)
        t["runs"] += 1
        t["chosen"] += meets(rows[chosen])
        best = max(NETS, key=lambda k: max(res["curves"][k][1]))
        t["best"] += meets(rows[best])
        t["nets"] += ok
        name = Path(p).name.replace("{}", "N")
        print(f"| {seed} | {name} | " + " | ".join(cells)
              + f" | {'yes' if meets(rows[chosen]) else 'no'}"
              f" | {'yes' if meets(rows[best]) else 'no'} ({best})"
              f" | {ok} of 3 |")


def correlation(a: list[float], b: list[float]) -> float:
    ma, mb = sum(a) / len(a), sum(b) / len(b)
    cov = sum((x - ma) * (y - mb) for x, y in zip(a, b, strict=True))
    return cov / (sum((x - ma) ** 2 for x in a) * sum((y - mb) ** 2 for y in b)) ** 0.5


print()
for p, t in totals.items():
    n = len(t["sims"])
    if not n:
        continue
    print(f"- `{Path(p).name.replace('{}', 'N')}`: chosen network meets both goals on {t['chosen']} of "
          f"{t['runs']} seeds (best-validated pick: {t['best']}), {t['nets']} of {n} networks; "
          f"sim {min(t['sims']):.4f}-{max(t['sims']):.4f} "
          f"(mean {sum(t['sims']) / n:.4f}, {sum(s >= SIM_GOAL for s in t['sims'])} >= {SIM_GOAL}); "
          f"real {min(t['reals']):.3f}-{max(t['reals']):.3f} (mean {sum(t['reals']) / n:.3f}, "
          f"{sum(r >= REAL_GOAL for r in t['reals'])} >= {REAL_GOAL}); mean phase "
          f"{min(t['phases']):.2f}-{max(t['phases']):.2f} ms (mean {sum(t['phases']) / n:.2f}); stray onsets "
          f"in the bin before / after a missed target: {t['early']} / {t['late']}; correlation of mean "
          f"phase and real: {correlation(t['phases'], t['reals']):.2f}")
