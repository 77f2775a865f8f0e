import sys, numpy as np
from cntrain.tasks import pendulum
from cntrain.baselines.pendulum_control import DPController
E = int(sys.argv[1])
dp = DPController()
r, _ = pendulum.run_episodes(dp, list(range(10000, 10000 + E)), apply=1)
print("dp", E, r.mean())
