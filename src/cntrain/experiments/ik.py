"""Inverse kinematics experiment: paper Section 4.2, Table 3 and Figure 5.

Per network size ``[w] * depth``: CNT's theta_1..3 (critic ``-||FK(g(x)) - x||``, Eq. 1-3
on the joint-limit-bounded outputs, see :mod:`cntrain.tasks.ik`); ``cnt_best`` (beyond the
paper: all N CNT networks answer, the critic keeps the closest, :class:`BestByCritic`); phi (supervised on
``(x, q)`` pairs), the 6-member joint-range ensemble and the gradient oracle
(:mod:`cntrain.baselines.ik`); once, Jacobian IK (:mod:`cntrain.baselines.jacobian_ik`).
Metrics over the test targets: distance to the target and to the Jacobian-IK solution's
end-effector (the paper's metric, its 100-target test set = our first 100 targets).

    cntrain reproduce ik --budget quick|paper --sizes 200,1000,3000 --out DIR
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
from ..baselines.ik import train_oracle, train_partitioned
from ..baselines.jacobian_ik import JacobianResult, jacobian_ik
from ..baselines.supervised import train_supervised
from ..core.checkpoint import FORMAT, VERSION, atomic_save, atomic_write_text
from ..core.ensemble import BestByCritic
from ..core.ranking import Distance
from ..core.trainer import CollaborativeTrainer
from ..tasks import ik as task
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

__all__ = ["IKConfig", "PAPER", "BUDGETS", "config_for", "lr_at", "run", "save_ik_checkpoint"]

Budget = Literal["quick", "paper"]
Method = Literal["cnt", "phi", "oracle", "ensemble"]

# Table 3 of the paper: cm between the model's end-effector and the Jacobian IK solution's, 100 targets.
PAPER: dict[str, dict[str, float]] = {
    "phi@200": {"mean": 6.4, "std": 1.52}, "theta1@200": {"mean": 4.20, "std": 0.71},
    "theta2@200": {"mean": 4.10, "std": 0.72}, "theta3@200": {"mean": 4.15, "std": 0.71},
    "ensemble@200": {"mean": 2.98, "std": 0.78},
    "phi@1000": {"mean": 6.13, "std": 1.65}, "theta1@1000": {"mean": 2.12, "std": 0.23},
    "theta2@1000": {"mean": 2.12, "std": 0.23}, "theta3@1000": {"mean": 2.19, "std": 0.23},
    "ensemble@1000": {"mean": 2.26, "std": 0.31},
    "phi@3000": {"mean": 5.91, "std": 1.55}, "theta1@3000": {"mean": 0.56, "std": 0.18},
    "theta2@3000": {"mean": 0.53, "std": 0.15}, "theta3@3000": {"mean": 0.54, "std": 0.19},
    "ensemble@3000": {"mean": 2.07, "std": 0.26},
}


@dataclass
class IKConfig:
    """Inverse kinematics experiment (paper Section 4.2, Table 3); defaults: the paper budget.

    ``--budget quick`` swaps in the short preset (``BUDGETS``) before other flags apply."""

    budget: Budget = "paper"
    """quick ([200]*3 only, CNT 10k steps, baselines fewer; <= 3 min on 2 cores) or paper (all sizes)."""
    out: Path = Path("runs/ik")
    """Output folder for results.json, table.md, curves_<size>.png, config.json, checkpoints/."""
    overwrite: bool = False
    """Replace an existing output folder."""
    quiet: bool = False
    """No progress bars."""
    seed: int = 0
    """Seed of initialisations and batches (test targets have their own, 2019)."""
    urdf: Path | None = None
    """URDF of the serial chain (default: the shipped Sawyer)."""
    ee: str | None = None
    """End-effector link of --urdf (default for the shipped Sawyer: right_hand)."""
    sizes: tuple[int, ...] = (200, 1000, 3000)
    """Hidden widths, one run each (paper: 200, 1000, 3000); `--sizes 200,1000` works too."""
    depth: int = 3
    """Hidden layers per network (paper: 3)."""
    methods: tuple[Method, ...] = ("cnt", "phi", "oracle", "ensemble")
    """Learned methods to train (Jacobian IK always runs: it is the reference)."""
    n_networks: int = 3
    """CNT networks trained together (paper: 3)."""
    batch_size: int = 256
    """Samples per step, for every learned method."""
    lr: float = 1e-3
    """Adam learning rate (start of the schedule) at widths up to lr_width, every learned method."""
    lr_width: int | None = 200
    """Wider than this, scale lr by lr_width / width (Adam moves a unit's output by about lr x fan-in
    per step: at [3000]*3 a rate of 1e-3 sends CNT's outputs into saturation, docs/kinematics.md); narrower
    networks keep lr; lr_final is kept, capped at the scaled rate.  None: lr at every width."""
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    """cosine decay to lr_final over max_steps (constant lets CNT hover, docs/kinematics.md ablation)."""
    lr_final: float = 5e-5
    """Final learning rate of the cosine schedule."""
    max_steps: int = 200_000
    """CNT steps (samples = max_steps * batch_size); the paper gives no IK budget, this is ours."""
    baseline_steps: int | None = None
    """Steps of phi and the oracle (None: max_steps, the samples CNT sees)."""
    ensemble_steps: int | None = None
    """Steps of each ensemble member (None: the baselines' steps)."""
    eval_every: int = 2000
    """Steps between validations (curves, best-parameter tracking)."""
    rank_on: Literal["bounded", "raw"] = "bounded"
    """Eq. 1-3 on the joint angles inside the limits (bounded) or on the pre-tanh outputs (raw)."""
    distance: Distance = "l1"
    """Eq. 1's per-sample distance: l1 (paper) or l2 (squared, beyond the paper)."""
    selection: Literal["random", "best", "ensemble"] = "random"
    """CNT network kept for inference: random (paper), best (validation) or average."""
    ensemble_joint: int = 0
    """Joint whose range splits the ensemble's training data (0 = right_j0, base yaw)."""
    ensemble_parts: int = 6
    """Ensemble members = equal ranges of that joint (paper: 6)."""
    jacobian_retries: int = 4
    """Jacobian IK starts per target: the neutral pose, then uniform random configurations."""
    jacobian_iterations: int = 50
    """Jacobian IK iterations per start (converged at 1 mm)."""
    n_val: int = 2000
    """Validation targets (curves, best-parameter tracking)."""
    n_test: int = 10_000
    """Test targets; the first n_paper_test of them are the paper-sized test set."""
    n_paper_test: int = 100
    """Size of the paper's test set (Table 3: 100 targets)."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    # phi and the ensemble plateau early (phi 71.4 cm at 12k steps, 70.5 at 48k; ensemble 39.5 cm at
    # 2000 steps per member, 39.3 at 8000: docs/results/ik-quick*, ik-48k), so the quick run gives
    # them fewer steps than CNT to fit in 3 minutes; the paper budget gives every method max_steps.
    "quick": {"sizes": (200,), "max_steps": 10_000, "baseline_steps": 4000, "ensemble_steps": 1000,
              "eval_every": 1000},
}


def config_for(budget: str, **overrides: Any) -> IKConfig:
    """The preset of ``budget`` with ``overrides`` on top."""
    cfg: IKConfig = preset(IKConfig, BUDGETS, budget, **overrides)
    return cfg


def lr_at(cfg: IKConfig, width: int) -> float:
    """Adam's starting rate at hidden width ``width``: ``lr * lr_width / width`` when wider than
    ``lr_width``, else ``lr``."""
    return cfg.lr if cfg.lr_width is None or width <= cfg.lr_width else cfg.lr * (cfg.lr_width / width)


def validate(cfg: IKConfig) -> KinematicChain:
    """Check the configuration before any work; returns the chain."""
    check_config(cfg, BUDGETS, [
        (len(cfg.sizes) >= 1 and min(cfg.sizes) >= 1, "--sizes needs widths >= 1"),
        (cfg.depth >= 1, "--depth must be >= 1"),
        (cfg.lr_width is None or cfg.lr_width >= 1, "--lr-width must be >= 1 (or None: no scaling)"),
        (cfg.baseline_steps is None or cfg.baseline_steps >= 1, "--baseline-steps must be >= 1"),
        (cfg.ensemble_steps is None or cfg.ensemble_steps >= 1, "--ensemble-steps must be >= 1"),
        (cfg.ensemble_parts >= 1, "--ensemble-parts must be >= 1"),
        (cfg.jacobian_retries >= 1 and cfg.jacobian_iterations >= 1, "--jacobian-* must be >= 1"),
        (1 <= cfg.n_paper_test <= cfg.n_test, "--n-paper-test must be in [1, n_test]"),
    ])
    chain = load_chain(cfg.urdf, cfg.ee)
    if not 0 <= cfg.ensemble_joint < chain.dof:
        raise ValueError(f"--ensemble-joint must be in [0, {chain.dof}) for this chain")
    return chain


def save_ik_checkpoint(path: Path, net: nn.Module, chain: KinematicChain, **info: Any) -> None:
    """An inference checkpoint (``cntrain.load`` / ``cntrain ik solve`` read it) with the chain."""
    atomic_save({"format": FORMAT, "version": VERSION, "inference": net,
                 "task": {"kind": "ik", "chain": chain.to_dict()}, **info}, path)


def _metrics(net: nn.Module, chain: KinematicChain, x: Tensor, jac: JacobianResult, k: int) -> dict[str, Any]:
    q, err = task.reach_errors(net, chain, x)
    jac_xyz = chain.fk(jac.q.to(q.dtype))
    vs_jac = (chain.fk(q) - jac_xyz).norm(dim=-1)
    return {**task.summarize_cm(err, vs_jac), f"first{k}": task.summarize_cm(err[:k], vs_jac[:k])}


def run_size(cfg: IKConfig, chain: KinematicChain, width: int, x_val: Tensor, x_test: Tensor,
             jac: JacobianResult) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """All learned methods at one width: rows keyed ``method@width`` and run info (curves)."""
    hidden, out, k = (width,) * cfg.depth, cfg.out, cfg.n_paper_test
    sample = task.target_sampler(chain)
    critic = task.ik_critic(chain, bounded=True)
    rows: dict[str, dict[str, Any]] = {}
    info: dict[str, Any] = {"curves": {}, "wall_s": {}, "samples": {}}
    lr = lr_at(cfg, width)
    sched: dict[str, Any] = dict(lr=lr, batch_size=cfg.batch_size, lr_schedule=cfg.lr_schedule,
                                 lr_final=min(cfg.lr_final, lr))

    def model() -> nn.Module:
        return task.make_network(chain, hidden, bounded=True)

    base_steps = cfg.baseline_steps or cfg.max_steps
    base: dict[str, Any] = dict(max_steps=base_steps, val_inputs=x_val, eval_every=cfg.eval_every,
                                patience=None, quiet=cfg.quiet, **sched)
    if "cnt" in cfg.methods:
        raw = cfg.rank_on == "raw"
        trainer = CollaborativeTrainer(
            lambda: task.make_network(chain, hidden, bounded=not raw), task.ik_critic(chain, bounded=not raw),
            n_networks=cfg.n_networks, seed=cfg.seed, selection=cfg.selection, quiet=cfg.quiet,
            distance=cfg.distance,
            log_dir=out / "tb" / f"cnt@{width}", task={"kind": "ik", "chain": chain.to_dict(), "raw": raw},
            **sched)
        res = trainer.fit(sample, max_steps=cfg.max_steps, val_inputs=x_val, eval_every=cfg.eval_every,
                          patience=None)
        if res.stop_reason == "interrupted":
            raise KeyboardInterrupt("ik has no --resume; rerun with --overwrite")
        bounds = [] if not raw else task.bound_layers(chain)
        nets = [nn.Sequential(n, *bounds) if raw else n for n in res.networks]
        for i, net in enumerate(nets):
            rows[f"theta{i + 1}@{width}"] = _metrics(net, chain, x_test, jac, k)
            info["curves"][f"theta{i + 1}"] = (res.history.samples, neg_log_error(res.history.val_score, i))
        best = BestByCritic(nets, critic).eval()  # beyond the paper; nets end inside the limits
        rows[f"cnt_best@{width}"] = _metrics(best, chain, x_test, jac, k)
        save_ik_checkpoint(out / "checkpoints" / f"cnt_best@{width}.pt", best, chain)
        trainer.save(out / "checkpoints" / f"cnt@{width}.pt")
        save_ik_checkpoint(out / "checkpoints" / f"theta@{width}.pt", nets[res.chosen], chain,
                           chosen=f"theta{res.chosen + 1}")
        info["wall_s"]["cnt"], info["samples"]["cnt"] = res.wall_s, res.samples_seen
        info["chosen"], info["collapses"] = f"theta{res.chosen + 1}", res.collapses
    runs: dict[str, Any] = {}
    if "phi" in cfg.methods:
        runs["phi"] = train_supervised(model, task.pair_sampler(chain), None, critic, seed=cfg.seed, **base)
    if "oracle" in cfg.methods:
        runs["oracle"] = train_oracle(model, chain, sample, critic, seed=cfg.seed, **base)
    for name, r in runs.items():
        rows[f"{name}@{width}"] = _metrics(r.network, chain, x_test, jac, k)
        info["curves"][name] = (r.history.samples, neg_log_error(r.history.val_score, 0))
        info["wall_s"][name], info["samples"][name] = r.wall_s, r.samples_seen
        save_ik_checkpoint(out / "checkpoints" / f"{name}@{width}.pt", r.network, chain)
    if "ensemble" in cfg.methods:
        members_base = {**base, "max_steps": cfg.ensemble_steps or base_steps}
        ens, members = train_partitioned(model, chain, critic, cfg.ensemble_joint, cfg.ensemble_parts,
                                         seed=cfg.seed, **members_base)
        rows[f"ensemble@{width}"] = _metrics(ens, chain, x_test, jac, k)
        info["wall_s"]["ensemble"] = sum(m.wall_s for m in members)
        info["samples"]["ensemble"] = sum(m.samples_seen for m in members)
        save_ik_checkpoint(out / "checkpoints" / f"ensemble@{width}.pt", ens, chain)
    return rows, info


def _table(rows: dict[str, dict[str, Any]], cfg: IKConfig, jac: JacobianResult, infos: dict[int, Any],
           wall: float) -> str:
    k = cfg.n_paper_test
    labels = {f"{m}@{w}": f"{label} [{w}]*{cfg.depth}" for w in cfg.sizes
              for m, label in [("phi", "phi (supervised)"), *[(f"theta{i + 1}", f"theta_{i + 1} (CNT)")
                                                              for i in range(cfg.n_networks)],
                               ("cnt_best", f"CNT, best of the {cfg.n_networks} per target by the critic"),
                               ("ensemble", f"ensemble ({cfg.ensemble_parts} ranges)"),
                               ("oracle", "oracle (backprop through FK)")] if f"{m}@{w}" in rows}
    labels["jacobian"] = "Jacobian IK"
    view = {key: {**r, "mean_vs_jacobian_k": r[f"first{k}"].get("mean_vs_jacobian"),
                  "std_vs_jacobian_k": r[f"first{k}"].get("std_vs_jacobian")} for key, r in rows.items()}
    paper = {key: {"mean": p["mean"], "std": p["std"]} for key, p in PAPER.items()}
    base = cfg.baseline_steps or cfg.max_steps
    steps = {"cnt": f"CNT {cfg.max_steps}", "phi": f"phi {base}", "oracle": f"oracle {base}",
             "ensemble": f"ensemble {cfg.ensemble_steps or base} per member"}
    notes = [
        f"budget `{cfg.budget}`, seed {cfg.seed}, {cfg.n_test} test targets (FK of uniform configurations, "
        f"seed 2019); 'ours mean/std' = distance from the end-effector to the target (cm); "
        f"'vs Jacobian' = to the end-effector of the Jacobian-IK solution, over the first {k} targets "
        "(the paper's Table 3 metric and test-set size, whose numbers are in the paper columns).",
        f"Jacobian IK (pytorch-kinematics PseudoInverseIK, position only, {cfg.jacobian_retries} starts from "
        f"the neutral pose then random, {cfg.jacobian_iterations} iterations, 1 mm): success "
        f"{100 * jac.success_rate:.2f}%, {1e3 * jac.seconds_per_solution:.3f} ms per solution.",
        "Steps: " + ", ".join(steps[m] for m in cfg.methods) + f"; batch {cfg.batch_size}, "
        "Adam " + ", ".join(f"{lr_at(cfg, w):.3g}" + (f" at [{w}]" if len(cfg.sizes) > 1 else "")
                            for w in cfg.sizes)
        + ("" if cfg.lr_width is None else f" (= {cfg.lr:g} x {cfg.lr_width} / width)")
        + f" {cfg.lr_schedule}"
        + (f" -> {cfg.lr_final:g} (at most the starting rate)" if cfg.lr_schedule == "cosine" else "")
        + f", Eq. 1-3 on {cfg.rank_on} outputs"
        + (" with squared distances (l2)." if cfg.distance == "l2" else "."),
        "Wall seconds per method: " + "; ".join(
            f"[{w}] " + ", ".join(f"{m} {s:.0f}" for m, s in infos[w]["wall_s"].items()) for w in cfg.sizes)
        + f"; total {wall:.0f} s.",
    ]
    extra = {f"vs Jacobian, {k} (cm)": "mean_vs_jacobian_k", "within 1 cm": "within_1cm",
             "within 1 mm": "within_1mm"}
    return markdown_table("Inverse kinematics (paper Table 3)", view, paper, labels, "cm", digits=3,
                          notes=notes, extra=extra)


def run(cfg: IKConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    chain = validate(cfg)
    created = prepare_out(cfg.out, cfg.overwrite, False)
    write_json(cfg.out / "config.json", cfg)
    t0 = time.perf_counter()
    sample = task.target_sampler(chain)
    x_val = sample(cfg.n_val, torch.Generator().manual_seed(10_000 + cfg.seed))
    x_test = sample(cfg.n_test, torch.Generator().manual_seed(2019))
    rows: dict[str, dict[str, Any]] = {}
    infos: dict[int, Any] = {}
    try:
        jac = jacobian_ik(chain, x_test, cfg.jacobian_retries, cfg.jacobian_iterations, seed=cfg.seed)
        rows["jacobian"] = {**task.summarize_cm(jac.error, torch.zeros_like(jac.error)),
                            f"first{cfg.n_paper_test}": task.summarize_cm(jac.error[: cfg.n_paper_test]),
                            "success_rate": jac.success_rate,
                            "seconds_per_solution": jac.seconds_per_solution}
        for width in cfg.sizes:
            r, infos[width] = run_size(cfg, chain, width, x_val, x_test, jac)
            rows.update(r)
    except Exception:
        if created:  # a failed run leaves nothing behind
            shutil.rmtree(cfg.out, ignore_errors=True)
        raise
    wall = time.perf_counter() - t0
    results: dict[str, Any] = {
        "experiment": "ik", "budget": cfg.budget, "metric": "end-effector distance to the target",
        "unit": "cm", "rows": rows, "paper": PAPER, "paper_metric": "mean_vs_jacobian (100 targets)",
        "wall_s": wall, "config": cfg, "chain": {"source": chain.source, "ee": chain.ee,
                                                 "joints": chain.joint_names},
        "cntrain_version": __version__, "machine": machine(), "runs": {str(w): i for w, i in infos.items()},
    }
    for width in cfg.sizes:
        plot_curves(cfg.out / f"curves_{width}.png", infos[width]["curves"], "samples seen",
                    "-log(validation distance to target, m)",
                    f"IK, [{width}]*{cfg.depth}, seed {cfg.seed} (paper Figure 5)",
                    references={"1 cm": -math.log(0.01)})
    atomic_write_text(cfg.out / "table.md", _table(rows, cfg, jac, infos, wall))
    write_json(cfg.out / "results.json", results)
    return results
