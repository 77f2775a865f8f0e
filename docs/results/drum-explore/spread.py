"""Why the drum validation falls after its early peak: a finished run's kept parameters (best
validation) against its last ones, on fresh training-like windows (rhythm seed 99,000, never used
in training): the training critic's mean score per network, how far apart the three networks'
commands are, and how often the three scores of a window (nearly) tie.

    python docs/results/drum-explore/spread.py runs/RUN [runs/RUN ...]
"""
import json
import sys

import torch

from cntrain.experiments import drum as ex
from cntrain.tasks import drum_material as material

FIELDS = ("headroom", "rebound_penalty", "height_penalty", "corners", "validation", "seed", "strict_weight",
          "explore_sigma", "batch_size", "max_steps", "eval_every", "replay_rounds")

for run in sys.argv[1:]:
    c = json.load(open(f"{run}/config.json"))
    cfg = ex.config_for(c["budget"], **{k: c[k] for k in FIELDS if k in c})
    trainer = ex.make_trainer(cfg)
    trainer.restore(f"{run}/checkpoints/cnt.pt")
    windows = material.training_windows(64, cfg.task, seed=99_000)
    x = windows[torch.randperm(len(windows), generator=torch.Generator().manual_seed(0))[:1024]]
    last = {k: v.clone() for k, v in trainer.ensemble.stacked_state().items()}
    for name, params in (("kept", trainer.state.best_params), ("last", last)):
        with torch.no_grad():
            current = trainer.ensemble.stacked_state()
            for k, v in params.items():
                current[k].copy_(v)
            y = trainer.ensemble(x)  # [3, B, 40] commands (rad/s)
            s = trainer.critic(x, y)  # [3, B], clean commands: no exploration noise
        apart = (y[:, None] - y[None]).abs().mean(-1).sum() / 6 / len(x)  # mean over the 3 pairs
        gap = s.max(0).values - s.min(0).values
        print(f"{run} {name}: critic {' / '.join(f'{v:.3f}' for v in s.mean(1).tolist())}; "
              f"commands apart {apart:.3f} rad/s; best-worst score gap: median {gap.median():.1e}, "
              f"< 1e-3 on {(gap < 1e-3).float().mean():.0%} of windows")
