"""The true-model planner (the CLI's cold CEM, 25 planned / 5 applied) scoring each plan by its
25-step return plus W x the return of a fixed energy-shaping controller flown M more steps from the
plan's end state (u = clip(k (-E) tanh(thdot / 0.2), -2, 2), E the unforced pendulum's energy, 0
upright at rest; with catch = 1, u = clip(-(20 th + 5 thdot), -2, 2) inside |th| < 0.6, |E| < 3):
a terminal value that sees past the plan with a controller smooth in the state, unlike the run's
own network (`../pendulum-terminal/`). 100 real episodes of reset(seed=10000..10099).

    cd docs/results/pendulum-energy
    OMP_NUM_THREADS=1 python tail_planner.py 25,1,0,1 50,1,0,1 > tail_planner.txt
    OMP_NUM_THREADS=1 python tail_planner.py 25,1,1,1 50,1,1,1 >> tail_planner.txt
"""
import sys, time
from pathlib import Path
sys.path.insert(0, str(Path(__file__).parent.parent / "pendulum-planner-warm"))
import torch
from planner_variants import CEM, SEEDS
from cntrain.tasks import pendulum

def tail_value(m, k=1.0, catch=False, deficit_w=0.0):
    def value(th, thdot):
        total = torch.zeros_like(th)
        for _ in range(m):
            e = pendulum.energy(th, thdot)
            u = (k * (-e) * torch.tanh(thdot / 0.2)).clamp(-2, 2)
            if catch:
                a = pendulum.angle_normalize(th)
                near = (a.abs() < 0.6) & (e.abs() < 3)
                u = torch.where(near, (-(20 * a + 5 * thdot)).clamp(-2, 2), u)
            th, thdot, r = pendulum.step(th, thdot, u)
            total += r
        if deficit_w:
            total = total - deficit_w * (-pendulum.energy(th, thdot)).clamp(min=0)
        return total
    return value

for spec in sys.argv[1:]:
    m, k, catch, w = spec.split(",")
    tv = tail_value(int(m), float(k), catch == "1")
    w = float(w)
    critic = pendulum.make_critic(terminal=lambda th, thdot: w * tv(th, thdot))
    t = time.time()
    n = 100
    returns, _ = pendulum.run_episodes(CEM(critic), SEEDS[:n])
    print(f"M={m} k={k} catch={catch} W={w}: planner25 mean {returns.mean():.2f} ({time.time()-t:.0f} s)", flush=True)
