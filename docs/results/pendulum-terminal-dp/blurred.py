"""CNT's quick recipe with a Gaussian-blurred DP value as the terminal value (beyond the paper;
a measured ablation, not a CLI option).

    OMP_NUM_THREADS=1 python docs/results/pendulum-terminal-dp/blurred.py dp|energy SIG_TH SIG_W SEED OUT

`dp`: `--budget quick --recipe recommended --methods cnt --terminal-value dp --terminal-weight 1`
with the grid's value (175 steps to go) convolved with a Gaussian of std SIG_TH rad along th
(periodic) and SIG_W rad/s along thdot (edges repeated) before it is interpolated.
`energy`: the recipe's own critic (25-step return + 100 x the energy-deficit value) plus the
blurred DP value (weight 1). The experiment code is patched for the run (its `config.json` shows
the unpatched `terminal_value`), so the script writes `value_patch.json` beside the results.
"""

import json
import math
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

from cntrain.baselines import pendulum_control
from cntrain.cli import main as cli
from cntrain.tasks import pendulum


def gaussian(sigma: float, step: float) -> torch.Tensor:
    """A normalised Gaussian kernel of std ``sigma`` on a grid of spacing ``step``: [2n + 1]."""
    n = max(1, int(3 * sigma / step))
    x = torch.arange(-n, n + 1, dtype=torch.float64) * step
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    return g / g.sum()


def blur(dp: pendulum_control.DPController, v: torch.Tensor, sig_th: float, sig_w: float) -> torch.Tensor:
    """``v: [n_theta, n_speed]`` smoothed along th (periodic) and thdot (edges repeated)."""
    gt = gaussian(sig_th, 2 * math.pi / dp.n_theta)
    gw = gaussian(sig_w, 2 * dp.dyn.max_speed / (dp.n_speed - 1))
    nt, nw = len(gt) // 2, len(gw) // 2
    out = torch.cat([v[-nt:], v, v[:nt]], 0)  # [n_theta + 2 nt, n_speed]
    out = F.conv1d(out.T[:, None], gt[None, None]).squeeze(1).T  # [n_theta, n_speed]
    out = F.pad(out[None], (nw, nw), mode="replicate")[0]
    return F.conv1d(out[:, None], gw[None, None]).squeeze(1)


def main() -> int:
    mode, seed, out = sys.argv[1], sys.argv[4], Path(sys.argv[5])
    sig_th, sig_w = float(sys.argv[2]), float(sys.argv[3])
    if mode not in ("dp", "energy"):
        raise SystemExit(f"mode {mode!r}: use dp or energy")

    def blurred_terminal(self: pendulum_control.DPController, steps_to_go: int):
        vb = blur(self, self.values[self.steps - steps_to_go], sig_th, sig_w)
        return lambda th, thdot: self._interp(vb, th.double(), thdot.double())

    args = ["reproduce", "pendulum", "--budget", "quick", "--recipe", "recommended", "--methods", "cnt",
            "--seed", seed, "--episodes", "100", "--quiet", "--overwrite", "--out", str(out)]
    if mode == "dp":
        pendulum_control.DPController.terminal = blurred_terminal  # type: ignore[method-assign]
        args += ["--terminal-value", "dp", "--terminal-weight", "1"]
    else:
        value = blurred_terminal(pendulum_control.DPController(), 175)
        deficit_value = pendulum.energy_deficit_value

        def patched(dyn: pendulum.PendulumDynamics = pendulum.PendulumDynamics(), target: float = 0.0):
            # the recipe multiplies this by its terminal weight, 100: deficit x 100 + blurred value x 1
            # (target: `--energy-target`, added after these runs; the runs used 0)
            deficit = deficit_value(dyn, target)
            return lambda th, thdot: deficit(th, thdot) + value(th, thdot).to(th.dtype) / 100.0

        pendulum.energy_deficit_value = patched  # type: ignore[assignment]
    rc = cli(args)
    patch = {"script": "docs/results/pendulum-terminal-dp/blurred.py", "mode": mode, "sigma_th_rad": sig_th,
             "sigma_thdot_rad_s": sig_w, "value": "DP grid value, 175 steps to go, Gaussian-blurred"
             + (" (weight 1)" if mode == "dp" else ", added to the recipe's 100 x energy deficit (weight 1)")}
    (out / "value_patch.json").write_text(json.dumps(patch, indent=2) + "\n")
    return rc


if __name__ == "__main__":
    sys.exit(main())
