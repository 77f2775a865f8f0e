"""True-model CEM (1000 samples, 100 elites) with a warm start, optional Adam refinement; usage: H APPLY EPISODES ITERATIONS [GRAD_STEPS]."""
import math, sys, time
import numpy as np, torch
from cntrain.tasks import pendulum
from cntrain.baselines.pendulum_control import DPController

H, A, E = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
P, K, IT = 1000, 100, int(sys.argv[4])
GR = int(sys.argv[5]) if len(sys.argv) > 5 else 0
gen = torch.Generator().manual_seed(0)
state = {}
def plan(obs, t):
    x = torch.as_tensor(obs, dtype=torch.float64)
    e = x.shape[0]
    mu = torch.zeros(e, H, dtype=torch.float64)
    if t > 0 and "mu" in state:
        mu[:, :H - A] = state["mu"][:, A:]
    sigma = torch.full_like(mu, 2.0)
    best = mu.clone(); best_ret = pendulum.rollout(x, best[None], )[0][0]
    rows = torch.arange(e)
    for _ in range(IT):
        seqs = (mu + sigma * torch.randn(P, e, H, generator=gen, dtype=torch.float64)).clamp(-2, 2)
        seqs[0] = best
        ret = pendulum.rollout(x, seqs)[0]
        top = ret.topk(K, dim=0)
        elite = seqs[top.indices, rows]
        mu, sigma = elite.mean(0), elite.std(0) + 1e-3
        better = top.values[0] > best_ret
        best[better] = elite[0][better]; best_ret = torch.where(better, top.values[0], best_ret)
    if GR:
        cand = torch.cat([best[None], elite[:7]], 0)  # [8, E, H]
        z = torch.atanh((cand / 2).clamp(-0.999, 0.999)).clone().requires_grad_(True)
        opt = torch.optim.Adam([z], lr=0.05)
        for _ in range(GR):
            ret = pendulum.rollout_loop(x, 2 * torch.tanh(z))[0]
            opt.zero_grad(); (-ret.sum()).backward(); opt.step()
        with torch.no_grad():
            u = 2 * torch.tanh(z); ret = pendulum.rollout(x, u)[0]
            i = ret.argmax(0); cb = u[i, rows]; cr = ret[i, rows]
            better = cr > best_ret
            best[better] = cb[better]
    state["mu"] = best.clone()
    return best.float().numpy()
t0 = time.time()
seeds = list(range(10000, 10000 + E))
r, _ = pendulum.run_episodes(plan, seeds, apply=A)
print(f"H={H} A={A} it={IT} gr={GR} E={E}: mean {r.mean():.2f}  ({time.time()-t0:.0f}s)")

