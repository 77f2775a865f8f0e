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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .. import __version__
from ..baselines.supervised import train_supervised
from ..core.checkpoint import atomic_write_text, read_checkpoint, save_network
from ..tasks.ik import FK_PAPER as PAPER
from ..tasks.ik import fk_task
from ..tasks.kinematics import KinematicChain, load_chain
from .common import (
    TEST_SEED,
    RunOptions,
    derive_seed,
    fit_resumable,
    machine,
    markdown_table,
    neg_log_error,
    output_folder,
    plot_curves,
    preset,
    require,
    seed_check,
    training_checks,
    write_json,
)

__all__ = ["FKConfig", "PAPER", "BUDGETS", "config_for", "run"]


@dataclass
class FKConfig(RunOptions):
    """Forward kinematics experiment (paper Section 4.1, Table 2); defaults: the paper budget.

    ``--budget quick`` (10k steps, about 2.5 min on 2 CPU cores) swaps in the short preset
    (``BUDGETS``) before other flags apply."""

    out: Path = Path("runs/fk")
    """Output folder for results.json, table.md, curves.png, config.json, checkpoints/."""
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
    require(cfg.budget, BUDGETS, [*training_checks(cfg), seed_check(cfg.seed),
                                  (cfg.n_val >= 1 and cfg.n_test >= 1, "--n-val and --n-test must be >= 1")])
    return load_chain(cfg.urdf, cfg.ee)


def run(cfg: FKConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content.

    With ``--resume``, CNT continues from ``checkpoints/cnt.pt`` and a finished phi is read
    from ``checkpoints/phi.pt`` (the numbers equal those of an uninterrupted run)."""
    chain = validate(cfg)
    with output_folder(cfg) as t0:
        t = fk_task(chain, cfg.hidden, cfg.n_test, TEST_SEED)
        assert t.evaluate is not None
        q_val = t.inputs(cfg.n_val, derive_seed(cfg.seed, "val_inputs"))
        sched: dict[str, Any] = dict(lr=cfg.lr, batch_size=cfg.batch_size, seed=cfg.seed,
                                     lr_schedule=cfg.lr_schedule, lr_final=cfg.lr_final)
        cnt_path, phi_path = cfg.out / "checkpoints" / "cnt.pt", cfg.out / "checkpoints" / "phi.pt"
        trainer = t.trainer(n_networks=cfg.n_networks, selection=cfg.selection, quiet=cfg.quiet,
                            schedule_steps=cfg.max_steps, log_dir=cfg.out / "tb" / "cnt",
                            task={"kind": "fk", "chain": chain.to_dict()}, **sched)
        res = fit_resumable(trainer, t.sample, cnt_path, cfg.resume, cfg.eval_every * 5,
                            max_steps=cfg.max_steps, val_inputs=q_val, eval_every=cfg.eval_every,
                            patience=cfg.patience)
        if cfg.resume and phi_path.exists():
            saved = read_checkpoint(phi_path)
            phi_net, phi_hist, phi_wall = saved["inference"], saved["history"], saved["wall_s"]
        else:
            phi = train_supervised(t.make_network, t.sample, chain.fk, t.critic, max_steps=res.steps,
                                   schedule_steps=cfg.max_steps, val_inputs=q_val, eval_every=cfg.eval_every,
                                   patience=None, quiet=cfg.quiet, log_dir=cfg.out / "tb" / "phi", **sched)
            phi_net, phi_hist, phi_wall = phi.network, phi.history.to_dict(), phi.wall_s
            save_network(phi_path, phi_net, history=phi_hist, wall_s=phi_wall,
                         task={"kind": "fk", "chain": chain.to_dict()})
        rows = {"phi": t.evaluate(phi_net)}
        curves = {"phi": (phi_hist["samples"], neg_log_error(phi_hist["val_score"], 0))}
        for i, net in enumerate(res.networks):
            rows[f"theta{i + 1}"] = t.evaluate(net)
            curves[f"theta{i + 1}"] = (res.history.samples, neg_log_error(res.history.val_score, i))
        if cfg.selection == "ensemble":
            rows["ensemble_average"] = t.evaluate(res.network)
        wall = time.perf_counter() - t0
        ratios = {k: rows[k]["mean"] / rows["phi"]["mean"] for k in rows if k != "phi"}
        results: dict[str, Any] = {
            "experiment": "fk", "budget": cfg.budget, "metric": "||FK(q) - g(q)||", "unit": "cm",
            "rows": rows, "paper": PAPER, "wall_s": wall, "config": cfg, "cntrain_version": __version__,
            "machine": machine(), "ratio_to_phi": ratios,
            "runs": [{"cnt_wall_s": res.wall_s, "phi_wall_s": phi_wall, "cnt_stop": res.stop_reason,
                      "cnt_samples": res.samples_seen, "phi_samples": phi_hist["samples"][-1],
                      "chosen": f"theta{res.chosen + 1}", "collapses": res.collapses, "curves": curves}],
        }
        labels = {"phi": "phi (supervised)",
                  **{f"theta{i + 1}": f"theta_{i + 1} (CNT)" for i in range(cfg.n_networks)}}
        if cfg.selection == "ensemble":
            labels["ensemble_average"] = f"CNT, output average of the {cfg.n_networks}"
        notes = [f"budget `{cfg.budget}`, seed {cfg.seed}, {cfg.n_test} test configurations uniform "
                 f"within the limits of {chain.source} -> {chain.ee}; wall {wall:.0f} s "
                 f"(CNT {res.wall_s:.0f}, phi {phi_wall:.0f}); samples seen: {res.samples_seen} each "
                 f"({res.stop_reason}); kept for "
                 f"inference ({cfg.selection}): theta{res.chosen + 1}"
                 + (" (the average's row)" if cfg.selection == "ensemble" else "") + ".",
                 "std = standard deviation of the distance over the test configurations.",
                 "Ratios to phi: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items())]
        atomic_write_text(cfg.out / "table.md", markdown_table(
            "Forward kinematics (paper Table 2): distance to the true end-effector position", rows, PAPER,
            labels, "cm", notes=notes))
        plot_curves(cfg.out / "curves.png", curves, "samples seen", "-log(validation distance, m)",
                    f"Forward kinematics, seed {cfg.seed} (paper Figure 4)",
                    references={"paper phi (3.57 cm)": -math.log(PAPER["phi"]["mean"] / 100)})
        write_json(cfg.out / "results.json", results)
        return results
