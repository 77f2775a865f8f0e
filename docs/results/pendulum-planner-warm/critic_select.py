"""Per-query critic selection among a run's kept CNT networks (policy.pt): the plan with the best
true 25-step return is applied (5 torques), against each network alone. 100 episodes, reset(10000..)."""
import sys, numpy as np, torch
from cntrain.core.checkpoint import read_checkpoint
from cntrain.tasks import pendulum as task
nets = [n.eval() for n in read_checkpoint(sys.argv[1])["networks"]]
def selector(group):
    def plan(obs, t):
        x = torch.as_tensor(obs)
        with torch.no_grad():
            ys = torch.stack([n(x) for n in group])  # [M, E, 25]
            ret = task.rollout(x, ys)[0]  # [M, E]
            return ys[ret.argmax(0), torch.arange(x.shape[0])].numpy()
    return plan
seeds = range(10000, 10100)
for j, n in enumerate(nets):
    r, _ = task.run_episodes(task.network_planner(n), seeds, apply=5); print(f"theta{j+1} alone: {r.mean():.2f}")
r, _ = task.run_episodes(selector(nets), seeds, apply=5)
print(f"per-query best of the {len(nets)} by the 25-step critic: {r.mean():.2f}")
