"""Travel time of one full-speed down stroke from rest, per start height and plant.

    PYTHONPATH=src .venv/bin/python docs/results/drum-robust/stroke_times.py

A stick at rest at ``phi0`` gets ``-u_max`` (-30 rad/s) from t = 0; printed: the ms of the
first onset and its impact speed, on the nominal plant, the stand-in's plant
(``drum_real.real_plant``) and the two corners of ``PlantCorners(0.2, 2)``.
"""

from __future__ import annotations

import torch

from cntrain.tasks.drum import PlantCorners
from cntrain.tasks.drum_plant import DrumConfig, PlantParams, StickState, simulate
from cntrain.tasks.drum_real import real_plant

cfg = DrumConfig()
nominal, slow, fast = PlantCorners(0.2, 2).with_nominal(cfg.plant)
plants: dict[str, PlantParams] = {"nominal": nominal, "stand-in": real_plant(cfg), "slow corner": slow,
                                  "fast corner": fast}
heights = (1.0, 0.5, 0.2, 0.15, 0.1, 0.05)
print("start height (rad): " + "  ".join(f"{h:>12g}" for h in heights))
for name, p in plants.items():
    cells = []
    for h in heights:
        state = StickState(torch.tensor([h]), torch.zeros(1), torch.zeros(1, p.delay_ms))
        loud = simulate(state, torch.full((1, 150), -cfg.command_scale), cfg, p).loudness[0]
        t = int((loud > 0).nonzero()[0])
        cells.append(f"{t:>3d} ms {float(loud[t]):4.1f}/s")
    print(f"{name:>19}: " + "  ".join(f"{c:>12}" for c in cells))
