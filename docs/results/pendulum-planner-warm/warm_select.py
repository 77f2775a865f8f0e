"""Per-query selection by the true 25-step return between the CNT network's plan and the last
applied plan shifted by its 5 executed torques (its 20 remaining torques, then the last one held
for 5 steps, or then the network's own last 5): a warm start without any search. Also with all
of a run's kept networks as candidates. 100 episodes, reset(10000..10099).

    python warm_select.py RUN/checkpoints/policy.pt
"""
import sys

import torch

from cntrain.core.checkpoint import read_checkpoint
from cntrain.core.ensemble import EnsembleAverage
from cntrain.tasks import pendulum as task

ck = read_checkpoint(sys.argv[1])
nets = [n.eval() for n in ck["networks"]]
chosen = int(ck.get("chosen", 0))  # index of the network the run kept for inference


def selector(group: list, pad: str):
    state: dict = {"prev": None}

    def plan(obs, t):
        x = torch.as_tensor(obs)
        with torch.no_grad():
            ys = torch.stack([n(x) for n in group])  # [M, E, 25]
            cands = [ys]
            if state["prev"] is not None and t > 0:
                rest = state["prev"][:, 5:]  # [E, 20]
                tail = rest[:, -1:].expand(-1, 5) if pad == "hold" else ys[0, :, 20:]
                cands.append(torch.cat([rest, tail], dim=1).unsqueeze(0))
            c = torch.cat(cands)  # [M(+1), E, 25]
            ret = task.rollout(x, c)[0]  # [M(+1), E]
            best = c[ret.argmax(0), torch.arange(x.shape[0])]
            state["prev"] = best
            return best.numpy()
    return plan


seeds = range(10000, 10100)
print("chosen network:", f"theta{chosen + 1}")
r, _ = task.run_episodes(task.network_planner(nets[chosen]), seeds, apply=5)
print(f"theta{chosen + 1} alone: {r.mean():.2f}")
for pad in ("hold", "net"):
    r, _ = task.run_episodes(selector([nets[chosen]], pad), seeds, apply=5)
    print(f"theta{chosen + 1} or the shifted last plan (pad {pad}): {r.mean():.2f}")
    r, _ = task.run_episodes(selector(nets, pad), seeds, apply=5)
    print(f"best of the {len(nets)} networks or the shifted last plan (pad {pad}): {r.mean():.2f}")
r, _ = task.run_episodes(task.network_planner(EnsembleAverage(nets).eval()), seeds, apply=5)
print(f"the average of the {len(nets)} networks' plans: {r.mean():.2f}")
