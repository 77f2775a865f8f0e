"""CNT's quick recipe with a small share of the DP value added to its energy value (beyond the paper;
a measured ablation, not a CLI option): the critic is the 25-step return + 100 x the energy deficit
+ W_DP x the 300 x 301 grid's optimal value with 175 steps to go (unblurred), so the energy value
does most of the ranking and the DP value, scaled down with its roughness, can break the ties
between swinging one way or the other near the bottom.

    OMP_NUM_THREADS=1 python docs/results/pendulum-terminal-dp/energy_dp.py W_DP SEED OUT

The experiment code is patched for the run (its `config.json` shows the recipe's unpatched
`terminal_value energy`), so the script writes `value_patch.json` beside the results.
"""

import json
import sys
from pathlib import Path

from cntrain.baselines import pendulum_control
from cntrain.cli import main as cli
from cntrain.tasks import pendulum


def main() -> int:
    w_dp, seed, out = float(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
    value = pendulum_control.DPController().terminal(175)
    deficit_value = pendulum.energy_deficit_value

    def patched(dyn: pendulum.PendulumDynamics = pendulum.PendulumDynamics(), target: float = 0.0):
        # the recipe multiplies this by its terminal weight, 100: deficit x 100 + DP value x w_dp
        deficit = deficit_value(dyn, target)
        return lambda th, thdot: deficit(th, thdot) + value(th, thdot).to(th.dtype) * (w_dp / 100.0)

    pendulum.energy_deficit_value = patched  # type: ignore[assignment]
    rc = cli(["reproduce", "pendulum", "--budget", "quick", "--recipe", "recommended", "--methods", "cnt",
              "--seed", seed, "--episodes", "100", "--quiet", "--overwrite", "--out", str(out)])
    patch = {"script": "docs/results/pendulum-terminal-dp/energy_dp.py", "dp_weight": w_dp,
             "value": "100 x energy deficit + dp_weight x DP grid value (175 steps to go, unblurred)"}
    (out / "value_patch.json").write_text(json.dumps(patch, indent=2) + "\n")
    return rc


if __name__ == "__main__":
    sys.exit(main())
