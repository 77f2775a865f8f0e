"""Forward kinematics experiment: paper Section 4.1 ("Forward Kinematics"), Table 2, Figure 4.

Input: D joint angles uniform within the limits; output: the end-effector xyz.  phi is
supervised on FK labels, CNT's theta_1..3 get the critic ``-||FK(q) - g(q)||``; same
architecture (3 x 200 ReLU), optimiser, initialisation (phi = theta_1's) and batches.
Reported: mean and std of ``||FK(q) - g(q)||`` in cm over 10,000 test configurations,
and ``-log(distance)`` against samples seen (Figure 4).

    cntrain reproduce fk --budget quick|paper --out DIR
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor, nn

from .. import __version__
from ..baselines.supervised import train_supervised
from ..core.checkpoint import atomic_write_text
from ..core.trainer import CollaborativeTrainer
from ..nets import mlp
from ..tasks.ik import fk_critic
from ..tasks.kinematics import KinematicChain, load_chain
from .common import (
    check_config,
    machine,
    markdown_table,
    neg_log_error,
    plot_curves,
    prepare_out,
    preset,
    write_json,
)

__all__ = ["FKConfig", "PAPER", "BUDGETS", "config_for", "run"]

Budget = Literal["quick", "paper"]

# Table 2 of the paper: mean Euclidean distance (cm) and its standard deviation.
PAPER = {"phi": {"mean": 3.57, "std": 0.41}, "theta1": {"mean": 3.71, "std": 0.41},
         "theta2": {"mean": 3.66, "std": 0.39}, "theta3": {"mean": 3.69, "std": 0.45}}


@dataclass
class FKConfig:
    """Forward kinematics experiment (paper Section 4.1, Table 2); defaults: the paper budget.

    ``--budget quick`` swaps in the short preset (``BUDGETS``) before other flags apply."""

    budget: Budget = "paper"
    """quick (10k steps, about 2.5 min on 2 CPU cores) or paper (train to the plateau)."""
    out: Path = Path("runs/fk")
    """Output folder for results.json, table.md, curves.png, config.json, checkpoints/."""
    overwrite: bool = False
    """Replace an existing output folder."""
    quiet: bool = False
    """No progress bars."""
    seed: int = 0
    """Seed of initialisations and batches (test configurations have their own, 2019)."""
    urdf: Path | None = None
    """URDF of the serial chain (default: the shipped Sawyer)."""
    ee: str | None = None
    """End-effector link of --urdf (default for the shipped Sawyer: right_hand)."""
    hidden: tuple[int, ...] = (200, 200, 200)
    """Hidden layer widths (paper: three layers of 200 ReLU units)."""
    n_networks: int = 3
    """CNT networks trained together (paper: 3)."""
    batch_size: int = 256
    """Samples per step, for phi and CNT alike."""
    lr: float = 1e-3
    """Adam learning rate, shared by all networks."""
    lr_schedule: Literal["constant", "cosine"] = "constant"
    """constant (paper) or cosine decay to lr_final over max_steps."""
    lr_final: float = 5e-5
    """Final learning rate of the cosine schedule."""
    max_steps: int = 200_000
    """Step cap (samples seen = max_steps * batch_size)."""
    eval_every: int = 1000
    """Steps between validations."""
    patience: int | None = 20
    """Stop after this many validations without improvement of CNT's mean score (None: never)."""
    selection: Literal["random", "best", "ensemble"] = "random"
    """Network kept for inference: random (paper), best (validation) or ensemble average."""
    n_val: int = 2000
    """Validation configurations (stopping rule, best-parameter tracking, curves)."""
    n_test: int = 10_000
    """Test configurations for the table (paper: 10,000)."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {"max_steps": 10_000, "eval_every": 500, "patience": None},
}


def config_for(budget: str, **overrides: Any) -> FKConfig:
    """The preset of ``budget`` with ``overrides`` on top."""
    cfg: FKConfig = preset(FKConfig, BUDGETS, budget, **overrides)
    return cfg


def validate(cfg: FKConfig) -> KinematicChain:
    """Check the configuration before any work; returns the chain."""
    check_config(cfg, BUDGETS, [(len(cfg.hidden) >= 1 and min(cfg.hidden) >= 1,
                                 "--hidden needs widths >= 1")])
    return load_chain(cfg.urdf, cfg.ee)


@torch.no_grad()
def distances(net: nn.Module, chain: KinematicChain, q: Tensor) -> Tensor:
    """``||FK(q) - net(q)||: [M]`` in metres for ``q: [M, D]``."""
    d: Tensor = (chain.fk(q) - net(q)).norm(dim=-1)
    return d


def _cm(d: Tensor) -> dict[str, float]:
    return {"mean": 100 * float(d.mean()), "std": 100 * float(d.std()), "median": 100 * float(d.median()),
            "max": 100 * float(d.max())}


def run(cfg: FKConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    chain = validate(cfg)
    created = prepare_out(cfg.out, cfg.overwrite, False)
    write_json(cfg.out / "config.json", cfg)
    t0 = time.perf_counter()

    def sample(batch_size: int, generator: torch.Generator) -> Tensor:
        return chain.sample(batch_size, generator)

    def factory() -> nn.Module:
        return mlp(chain.dof, cfg.hidden, 3)

    q_val = chain.sample(cfg.n_val, torch.Generator().manual_seed(10_000 + cfg.seed))
    q_test = chain.sample(cfg.n_test, torch.Generator().manual_seed(2019))
    sched: dict[str, Any] = dict(lr=cfg.lr, batch_size=cfg.batch_size, seed=cfg.seed,
                                 lr_schedule=cfg.lr_schedule, lr_final=cfg.lr_final)
    critic = fk_critic(chain)
    try:
        trainer = CollaborativeTrainer(factory, critic, n_networks=cfg.n_networks, selection=cfg.selection,
                                       quiet=cfg.quiet, schedule_steps=cfg.max_steps,
                                       log_dir=cfg.out / "tb" / "cnt",
                                       task={"kind": "fk", "chain": chain.to_dict()}, **sched)
        res = trainer.fit(sample, max_steps=cfg.max_steps, val_inputs=q_val, eval_every=cfg.eval_every,
                          patience=cfg.patience)
        if res.stop_reason == "interrupted":
            raise KeyboardInterrupt("fk has no --resume; rerun with --overwrite")
        trainer.save(cfg.out / "checkpoints" / "cnt.pt")
        phi = train_supervised(factory, sample, chain.fk, critic, max_steps=res.steps,
                               schedule_steps=cfg.max_steps, val_inputs=q_val, eval_every=cfg.eval_every,
                               patience=None, quiet=cfg.quiet,
                               log_dir=cfg.out / "tb" / "phi", **sched)
    except Exception:
        if created:  # a failed run leaves nothing behind
            shutil.rmtree(cfg.out, ignore_errors=True)
        raise
    rows = {"phi": _cm(distances(phi.network, chain, q_test))}
    curves = {"phi": (phi.history.samples, neg_log_error(phi.history.val_score, 0))}
    for i, net in enumerate(res.networks):
        rows[f"theta{i + 1}"] = _cm(distances(net, chain, q_test))
        curves[f"theta{i + 1}"] = (res.history.samples, neg_log_error(res.history.val_score, i))
    wall = time.perf_counter() - t0
    ratios = {k: rows[k]["mean"] / rows["phi"]["mean"] for k in rows if k != "phi"}
    results: dict[str, Any] = {
        "experiment": "fk", "budget": cfg.budget, "metric": "||FK(q) - g(q)||", "unit": "cm", "rows": rows,
        "paper": PAPER, "wall_s": wall, "config": cfg, "cntrain_version": __version__, "machine": machine(),
        "ratio_to_phi": ratios,
        "runs": [{"cnt_wall_s": res.wall_s, "phi_wall_s": phi.wall_s, "cnt_stop": res.stop_reason,
                  "cnt_samples": res.samples_seen, "phi_samples": phi.samples_seen,
                  "chosen": f"theta{res.chosen + 1}", "collapses": res.collapses, "curves": curves}],
    }
    labels = {"phi": "phi (supervised)",
              **{f"theta{i + 1}": f"theta_{i + 1} (CNT)" for i in range(cfg.n_networks)}}
    notes = [f"budget `{cfg.budget}`, seed {cfg.seed}, {cfg.n_test} test configurations uniform within the "
             f"limits of {chain.source} -> {chain.ee}; wall {wall:.0f} s (CNT {res.wall_s:.0f}, "
             f"phi {phi.wall_s:.0f}); "
             f"samples seen: {res.samples_seen} each ({res.stop_reason}).",
             "std = standard deviation of the distance over the test configurations.",
             "Ratios to phi: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items())]
    atomic_write_text(cfg.out / "table.md", markdown_table("Forward kinematics (paper Table 2): distance to "
                                                           "the true end-effector position", rows, PAPER,
                                                           labels, "cm", notes=notes))
    plot_curves(cfg.out / "curves.png", curves, "samples seen", "-log(validation distance, m)",
                f"Forward kinematics, seed {cfg.seed} (paper Figure 4)",
                references={"paper phi (3.57 cm)": -math.log(PAPER["phi"]["mean"] / 100)})
    write_json(cfg.out / "results.json", results)
    return results
