"""Per weight W of `--terminal-value energy`: the chosen network's 100-episode mean on the evaluation
states (reset(seed=10000..10099)) beside its validation return (500 simulated reset-like episodes of a
validation seed, what the run itself selects by), per training seed; W = 0 is the quick recipe
without the value (`../pendulum-explore-k/k4m24-sN/`); E* is `--energy-target` (0 where not shown).

    python docs/results/pendulum-energy/weights.py
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).parent
BASE = HERE.parent / "pendulum-explore-k"
FOLDERS = {"0": (BASE, "k4m24"), "1": (HERE, "e1"), "3": (HERE, "e3"), "10": (HERE, "e10"),
           "30": (HERE, "e30"), "100": (HERE, "e100"), "300": (HERE, "e300"),
           "100, E* = 1": (HERE, "et1"), "100, E* = 3": (HERE, "et3")}  # E*: --energy-target


def chosen(folder: Path) -> tuple[float, float]:
    """(100-episode mean, validation return) of the run's chosen network."""
    r = json.loads((folder / "results.json").read_text())
    k = int(r["chosen"].removeprefix("theta")) - 1
    return r["rows_100"][r["chosen"]]["mean"], r["selection"]["kept_sim_return"][k]


def main() -> None:
    print("| W | seed: eval 100 (validation) ... | mean eval | mean validation |")
    print("|---|---|---|---|")
    for w, (where, prefix) in FOLDERS.items():
        runs = sorted(where.glob(f"{prefix}-s*"), key=lambda p: int(p.name.rsplit("-s", 1)[1]))
        got = [(p.name.rsplit("-s", 1)[1], *chosen(p)) for p in runs]
        if not got:
            continue
        cells = "; ".join(f"{s}: {e:.2f} ({v:.1f})" for s, e, v in got)
        print(f"| {w} | {cells} | {sum(e for _, e, _ in got) / len(got):.2f} "
              f"| {sum(v for _, _, v in got) / len(got):.2f} (over {len(got)} seeds) |")


if __name__ == "__main__":
    main()
