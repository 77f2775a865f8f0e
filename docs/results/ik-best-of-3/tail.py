"""Tail of the per-target errors of a run's three kept IK networks, and the per-target minimum.

    python tail.py RUN/checkpoints/cnt@W.pt W
"""
import sys, torch
from cntrain.core.trainer import CollaborativeTrainer
from cntrain.tasks import ik as task
from cntrain.tasks.kinematics import load_chain
from cntrain.core.checkpoint import read_checkpoint
path, width = sys.argv[1], int(sys.argv[2])
chain = load_chain(None, None)  # the shipped Sawyer
ck = read_checkpoint(path); c = ck["config"]
tr = CollaborativeTrainer(lambda: task.make_network(chain, (width,)*3, bounded=True), task.ik_critic(chain, True),
    n_networks=c["n_networks"], seed=c["seed"], lr=c["lr"], batch_size=c["batch_size"], lr_schedule=c["lr_schedule"],
    lr_final=c["lr_final"], selection=c["selection"], distance=c["distance"], quiet=True)
tr.restore(path)
res = tr.kept()
x = task.target_sampler(chain)(10000, torch.Generator().manual_seed(2019))
errs = []
with torch.no_grad():
    for net in res.networks:
        q, e = task.reach_errors(net, chain, x); errs.append(e)
E = torch.stack(errs)*100
for i, e in enumerate(E):
    print(f"theta{i+1}: mean {e.mean():.3f} median {e.median():.3f} p90 {e.quantile(.9):.3f} p99 {e.quantile(.99):.3f} max {e.max():.1f} >5cm {(e>5).float().mean():.4f} share of mean from >5cm {(e*(e>5)).sum()/e.sum():.3f}")
m = E.min(0).values
print(f"min over 3: mean {m.mean():.3f} median {m.median():.3f} p99 {m.quantile(.99):.3f} within1cm {(m<1).float().mean():.3f}")
# correlation of tails
big = E > 5
print("targets >5cm in all three:", big.all(0).sum().item(), "in any:", big.any(0).sum().item())
# where the shared misses lie: azimuth of the target around the base (deg) and distance from the z axis (m)
bad = big.all(0)
az, r = torch.rad2deg(torch.atan2(x[:, 1], x[:, 0])), x[:, :2].norm(dim=-1)
for name, sel in (("all targets", torch.ones_like(bad)), ("missed > 5 cm by all three", bad)):
    print(f"{name}: |azimuth| > 150 deg {(az[sel].abs() > 150).float().mean():.3f}, "
          f"radius < 0.2 m {(r[sel] < 0.2).float().mean():.3f}, median radius {r[sel].median():.3f} m, "
          f"median z {x[sel, 2].median():.3f} m")
