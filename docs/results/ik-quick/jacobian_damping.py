"""Jacobian IK on the Sawyer with the library's damping (1e-9) and ours (1e-6).

Run from the repository root: `OMP_NUM_THREADS=1 python docs/results/ik-quick/jacobian_damping.py`
(output of 2026-12-16 in `jacobian_damping.txt`). The quick run's settings: 10,000 targets of
seed 2019, 4 starts, 50 iterations, converged at 1 mm.
"""

import torch

from cntrain.baselines.jacobian_ik import jacobian_ik
from cntrain.tasks.ik import target_sampler
from cntrain.tasks.kinematics import sawyer

chain = sawyer()
x = target_sampler(chain)(10000, torch.Generator().manual_seed(2019))
for damping in (1e-9, 1e-6):
    r = jacobian_ik(chain, x, retries=4, max_iterations=50, damping=damping)
    err_um = float(r.error.mean()) * 1e6
    print(f"damping {damping:g}: solved {r.success_rate:.4f}, mean error {err_um:.2f} um, "
          f"{r.seconds_per_solution * 1e3:.2f} ms per solution")
