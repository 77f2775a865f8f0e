"""Score CNT's `cnt_best` row (all N networks answer, the IK critic keeps the closest per
target: cntrain.BestByCritic) from the training checkpoint of a finished `reproduce ik` run,
beside its theta rows, on the run's own 10,000 test targets and Jacobian-IK reference.

    python best_of_3.py RUN_DIR WIDTH [RUN_DIR WIDTH ...] > best_of_3.json

RUN_DIR holds config.json and checkpoints/cnt@WIDTH.pt (runs made before `cnt_best`
existed; today's `reproduce ik` writes the row itself), and writes checkpoints/cnt_best@WIDTH.pt
beside it, the module as `reproduce ik` saves it.
"""

import json
import sys
from pathlib import Path

import torch

from cntrain.baselines.jacobian_ik import jacobian_ik
from cntrain.core.ensemble import BestByCritic
from cntrain.core.trainer import CollaborativeTrainer
from cntrain.experiments import ik as exp
from cntrain.tasks import ik as task
from cntrain.tasks.kinematics import load_chain

out = {}
args = sys.argv[1:]
for run_dir, width in zip(args[::2], map(int, args[1::2]), strict=True):
    cfg = json.loads((Path(run_dir) / "config.json").read_text())
    chain = load_chain(None, None)
    path = Path(run_dir) / "checkpoints" / f"cnt@{width}.pt"
    c = torch.load(path, weights_only=False)["config"]
    trainer = CollaborativeTrainer(
        lambda: task.make_network(chain, (width,) * cfg["depth"], bounded=True), task.ik_critic(chain),
        n_networks=c["n_networks"], seed=c["seed"], lr=c["lr"], batch_size=c["batch_size"],
        lr_schedule=c["lr_schedule"], lr_final=c["lr_final"], selection=c["selection"],
        distance=c.get("distance", "l1"), quiet=True)
    trainer.restore(path)
    nets = trainer.kept().networks  # each at its best-validated parameters, as the run reported them
    x_test = task.target_sampler(chain)(cfg["n_test"], torch.Generator().manual_seed(2019))
    jac = jacobian_ik(chain, x_test, cfg["jacobian_retries"], cfg["jacobian_iterations"], seed=cfg["seed"])
    k = cfg["n_paper_test"]
    rows = {f"theta{i + 1}@{width}": exp._metrics(n, chain, x_test, jac, k) for i, n in enumerate(nets)}
    best = BestByCritic(nets, task.ik_critic(chain)).eval()
    rows[f"cnt_best@{width}"] = exp._metrics(best, chain, x_test, jac, k)
    exp.save_ik_checkpoint(path.with_name(f"cnt_best@{width}.pt"), best, chain)  # for `cntrain bench ik`
    out[run_dir] = rows
    print(run_dir, {key: round(r["mean"], 3) for key, r in rows.items()}, file=sys.stderr)
json.dump(out, sys.stdout, indent=1)
