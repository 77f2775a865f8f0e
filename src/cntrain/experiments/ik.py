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
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from torch import nn

from .. import __version__
from ..baselines.ik import train_oracle, train_partitioned
from ..baselines.jacobian_ik import JacobianResult, jacobian_ik
from ..baselines.supervised import train_supervised
from ..core.checkpoint import atomic_write_text, read_checkpoint, save_network
from ..core.ensemble import BestByCritic
from ..tasks import ik as task
from ..tasks.ik import IK_PAPER as PAPER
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

__all__ = ["IKConfig", "PAPER", "BUDGETS", "config_for", "lr_at", "run", "save_ik_checkpoint"]

Method = Literal["cnt", "phi", "oracle", "ensemble"]


@dataclass
class IKConfig(RunOptions):
    """Inverse kinematics experiment (paper Section 4.2, Table 3); defaults: the paper budget.

    ``--budget quick`` ([200]*3 only, CNT 10k steps, baselines fewer; <= 3 min on 2 cores) swaps
    in the short preset (``BUDGETS``) before other flags apply."""

    out: Path = Path("runs/ik")
    """Output folder for results.json, table.md, curves_<size>.png, config.json, checkpoints/."""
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
    per step: at [3000]*3 a rate of 1e-3 sends CNT's outputs into saturation); narrower networks
    keep lr; lr_final is kept, capped at the scaled rate.  None: lr at every width."""
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    """cosine decay to lr_final over max_steps (a constant rate lets CNT hover)."""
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
    selection: Literal["random", "best", "ensemble"] = "random"
    """CNT network kept for inference (checkpoints/theta@W.pt): random (paper), best (validation)
    or ensemble (output average of the N, also reported as row cnt_average@W)."""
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

    @property
    def patience(self) -> None:
        """IK trains to ``max_steps`` (no plateau stop), for :func:`training_checks`."""
        return None

    @property
    def hidden(self) -> tuple[int, ...]:
        """The narrowest run's hidden widths, for :func:`training_checks`."""
        return (min(self.sizes, default=1),) * max(self.depth, 1)


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    # phi and the ensemble plateau early, so the quick run gives them fewer steps than CNT to
    # fit in 3 minutes; the paper budget gives every method max_steps.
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
    require(cfg.budget, BUDGETS, [
        (len(cfg.sizes) >= 1 and min(cfg.sizes) >= 1, "--sizes needs widths >= 1"),
        (cfg.depth >= 1, "--depth must be >= 1"),
        seed_check(cfg.seed),
        *training_checks(cfg),
        (cfg.n_val >= 1 and cfg.n_test >= 1, "--n-val and --n-test must be >= 1"),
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
    save_network(path, net, task={"kind": "ik", "chain": chain.to_dict()}, **info)


def _baseline(cfg: IKConfig, path: Path, chain: KinematicChain,
              train: Callable[[], tuple[nn.Module, dict[str, Any]]]) -> tuple[nn.Module, dict[str, Any]]:
    """A baseline's network and record (history, wall_s, samples_seen): read from its checkpoint
    under ``--resume``, else ``train()``-ed (returns both) and saved there."""
    if cfg.resume and path.exists():
        saved = read_checkpoint(path)
        return saved["inference"], {k: saved[k] for k in ("history", "wall_s", "samples_seen")}
    net, record = train()
    save_ik_checkpoint(path, net, chain, **record)
    return net, record


def run_size(cfg: IKConfig, chain: KinematicChain, width: int, x_val: torch.Tensor,
             jac: JacobianResult) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """All learned methods at one width: rows keyed ``method@width`` and run info (curves)."""
    out, ck = cfg.out, cfg.out / "checkpoints"
    t = task.ik_task(chain, (width,) * cfg.depth, cfg.n_test, TEST_SEED, reference_q=jac.q,
                     first=cfg.n_paper_test)
    assert t.evaluate is not None
    rows: dict[str, dict[str, Any]] = {}
    info: dict[str, Any] = {"curves": {}, "wall_s": {}, "samples": {}}
    lr = lr_at(cfg, width)
    sched: dict[str, Any] = dict(lr=lr, batch_size=cfg.batch_size, lr_schedule=cfg.lr_schedule,
                                 lr_final=min(cfg.lr_final, lr))
    base_steps = cfg.baseline_steps or cfg.max_steps
    base: dict[str, Any] = dict(max_steps=base_steps, val_inputs=x_val, eval_every=cfg.eval_every,
                                patience=None, quiet=cfg.quiet, **sched)
    if "cnt" in cfg.methods:
        cnt_path = ck / f"cnt@{width}.pt"
        trainer = t.trainer(n_networks=cfg.n_networks, seed=cfg.seed, selection=cfg.selection,
                            quiet=cfg.quiet, log_dir=out / "tb" / f"cnt@{width}",
                            task={"kind": "ik", "chain": chain.to_dict()}, **sched)
        res = fit_resumable(trainer, t.sample, cnt_path, cfg.resume, cfg.eval_every * 5,
                            max_steps=cfg.max_steps, val_inputs=x_val, eval_every=cfg.eval_every,
                            patience=None)
        for i, net in enumerate(res.networks):
            rows[f"theta{i + 1}@{width}"] = t.evaluate(net)
            info["curves"][f"theta{i + 1}"] = (res.history.samples, neg_log_error(res.history.val_score, i))
        best = BestByCritic(res.networks, t.critic).eval()  # beyond the paper; nets end inside the limits
        rows[f"cnt_best@{width}"] = t.evaluate(best)
        if cfg.selection == "ensemble":
            rows[f"cnt_average@{width}"] = t.evaluate(res.network)
        save_ik_checkpoint(ck / f"cnt_best@{width}.pt", best, chain)
        save_ik_checkpoint(ck / f"theta@{width}.pt", res.network, chain, chosen=f"theta{res.chosen + 1}",
                           selection=cfg.selection)
        info["wall_s"]["cnt"], info["samples"]["cnt"] = res.wall_s, res.samples_seen
        info["chosen"], info["collapses"] = f"theta{res.chosen + 1}", res.collapses

    def supervised(name: str) -> Callable[[], tuple[nn.Module, dict[str, Any]]]:
        def train() -> tuple[nn.Module, dict[str, Any]]:
            if name == "phi":
                r = train_supervised(t.make_network, task.pair_sampler(chain), None, t.critic, seed=cfg.seed,
                                     **base)
            else:
                r = train_oracle(t.make_network, chain, t.sample, t.critic, seed=cfg.seed, **base)
            return r.network, {"history": r.history.to_dict(), "wall_s": r.wall_s,
                               "samples_seen": r.samples_seen}
        return train

    for name in ("phi", "oracle"):
        if name in cfg.methods:
            net, record = _baseline(cfg, ck / f"{name}@{width}.pt", chain, supervised(name))
            rows[f"{name}@{width}"] = t.evaluate(net)
            hist = record["history"]
            info["curves"][name] = (hist["samples"], neg_log_error(hist["val_score"], 0))
            info["wall_s"][name], info["samples"][name] = record["wall_s"], record["samples_seen"]
    if "ensemble" in cfg.methods:
        def members() -> tuple[nn.Module, dict[str, Any]]:
            ens, results = train_partitioned(t.make_network, chain, t.critic, cfg.ensemble_joint,
                                             cfg.ensemble_parts, seed=cfg.seed,
                                             **{**base, "max_steps": cfg.ensemble_steps or base_steps})
            return ens, {"history": [r.history.to_dict() for r in results],
                         "wall_s": sum(r.wall_s for r in results),
                         "samples_seen": sum(r.samples_seen for r in results)}

        ens, record = _baseline(cfg, ck / f"ensemble@{width}.pt", chain, members)
        rows[f"ensemble@{width}"] = t.evaluate(ens)
        info["wall_s"]["ensemble"], info["samples"]["ensemble"] = record["wall_s"], record["samples_seen"]
    return rows, info


def _table(rows: dict[str, dict[str, Any]], cfg: IKConfig, jac: JacobianResult, infos: dict[int, Any],
           wall: float) -> str:
    k = cfg.n_paper_test
    labels = {f"{m}@{w}": f"{label} [{w}]*{cfg.depth}" for w in cfg.sizes
              for m, label in [("phi", "phi (supervised)"), *[(f"theta{i + 1}", f"theta_{i + 1} (CNT)")
                                                              for i in range(cfg.n_networks)],
                               ("cnt_best", f"CNT, best of the {cfg.n_networks} per target by the critic"),
                               ("cnt_average", f"CNT, output average of the {cfg.n_networks}"),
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
        f"seed {TEST_SEED}); 'ours mean/std' = distance from the end-effector to the target (cm); "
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
        + ".",
        "Wall seconds per method: " + "; ".join(
            f"[{w}] " + ", ".join(f"{m} {s:.0f}" for m, s in infos[w]["wall_s"].items()) for w in cfg.sizes)
        + f"; total {wall:.0f} s.",
    ]
    if "cnt" in cfg.methods:
        notes.append(f"CNT network kept for inference ({cfg.selection}, checkpoints/theta@W.pt): "
                     + ", ".join(f"[{w}] {infos[w]['chosen']}" for w in cfg.sizes)
                     + (", the average's row cnt_average." if cfg.selection == "ensemble" else "."))
    extra = {f"vs Jacobian, {k} (cm)": "mean_vs_jacobian_k", "within 1 cm": "within_1cm",
             "within 1 mm": "within_1mm"}
    return markdown_table("Inverse kinematics (paper Table 3)", view, paper, labels, "cm", digits=3,
                          notes=notes, extra=extra)


def run(cfg: IKConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content.

    With ``--resume``, CNT continues from ``checkpoints/cnt@W.pt`` and finished baselines are read
    from their checkpoints (the numbers equal those of an uninterrupted run)."""
    chain = validate(cfg)
    with output_folder(cfg) as t0:
        sample = task.target_sampler(chain)
        x_val = sample(cfg.n_val, torch.Generator().manual_seed(derive_seed(cfg.seed, "val_inputs")))
        x_test = sample(cfg.n_test, torch.Generator().manual_seed(TEST_SEED))
        rows: dict[str, dict[str, Any]] = {}
        infos: dict[int, Any] = {}
        jac = jacobian_ik(chain, x_test, cfg.jacobian_retries, cfg.jacobian_iterations, seed=cfg.seed)
        rows["jacobian"] = {**task.summarize_cm(jac.error, torch.zeros_like(jac.error)),
                            f"first{cfg.n_paper_test}": task.summarize_cm(jac.error[: cfg.n_paper_test]),
                            "success_rate": jac.success_rate,
                            "seconds_per_solution": jac.seconds_per_solution}
        for width in cfg.sizes:
            r, infos[width] = run_size(cfg, chain, width, x_val, jac)
            rows.update(r)
        wall = time.perf_counter() - t0
        results: dict[str, Any] = {
            "experiment": "ik", "budget": cfg.budget, "metric": "end-effector distance to the target",
            "unit": "cm", "rows": rows, "paper": PAPER, "paper_metric": "mean_vs_jacobian (100 targets)",
            "wall_s": wall, "config": cfg, "chain": {"source": chain.source, "ee": chain.ee,
                                                     "joints": chain.joint_names},
            "cntrain_version": __version__, "machine": machine(),
            "runs": {str(w): i for w, i in infos.items()},
        }
        for width in cfg.sizes:
            plot_curves(cfg.out / f"curves_{width}.png", infos[width]["curves"], "samples seen",
                        "-log(validation distance to target, m)",
                        f"IK, [{width}]*{cfg.depth}, seed {cfg.seed} (paper Figure 5)",
                        references={"1 cm": -math.log(0.01)})
        atomic_write_text(cfg.out / "table.md", _table(rows, cfg, jac, infos, wall))
        write_json(cfg.out / "results.json", results)
        return results
