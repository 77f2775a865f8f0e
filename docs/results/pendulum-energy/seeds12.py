"""The quick recipe's chosen network against SB3 DDPG over twelve training seeds each (0-11), on
the 100 episodes of reset(seed=10000..10099) and over 10,000 episodes: per-seed figures, means,
standard deviations over seeds, Welch's t-test and the Mann-Whitney U test (rule in COMMANDS.md,
written before seeds 6-11 were run).

    python docs/results/pendulum-energy/seeds12.py > docs/results/pendulum-energy/seeds12.txt
"""

import json
import statistics
from pathlib import Path

from scipy import stats

HERE = Path(__file__).parent
SEEDS = range(12)


def figures(kind: str) -> tuple[list[float], list[float]]:
    """(100-episode means, 10,000-episode means) of ``e100`` (CNT, chosen) or ``ddpg``, per seed."""
    first, long = [], []
    for s in SEEDS:
        run = HERE / f"{kind}-s{s}"
        r = json.loads((run / "results.json").read_text())
        row = r["chosen"] if kind == "e100" else "ddpg"
        first.append(r["rows_100"][row]["mean"])
        long.append(json.loads((run / "eval-10000.json").read_text())["mean"])
    return first, long


def main() -> None:
    cnt, ddpg = figures("e100"), figures("ddpg")
    print("| seed | CNT (chosen), 100 | DDPG, 100 | CNT, 10,000 | DDPG, 10,000 |")
    print("|---|---|---|---|---|")
    for i, s in enumerate(SEEDS):
        print(f"| {s} | {cnt[0][i]:.2f} | {ddpg[0][i]:.2f} | {cnt[1][i]:.2f} | {ddpg[1][i]:.2f} |")
    for j, label in enumerate(("100 episodes", "10,000 episodes")):
        for name, sl in (("seeds 0-5", slice(0, 6)), ("seeds 6-11", slice(6, 12)), ("seeds 0-11", slice(0, 12))):
            a, b = cnt[j][sl], ddpg[j][sl]
            t = stats.ttest_ind(a, b, equal_var=False)
            u = stats.mannwhitneyu(a, b)
            print(f"{label}, {name}: CNT {statistics.mean(a):.2f} (sd {statistics.stdev(a):.2f}), DDPG "
                  f"{statistics.mean(b):.2f} (sd {statistics.stdev(b):.2f}); Welch t {t.statistic:.2f}, "
                  f"p {t.pvalue:.4f}; Mann-Whitney p {u.pvalue:.4f}")


if __name__ == "__main__":
    main()
