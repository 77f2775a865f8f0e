"""Griewank experiment: paper Section 4.1, Table 1 and Figure 3.

phi (supervised on f(x)) against CNT's theta_1..3 (critic -|f(x) - g(x)|), same
architecture (3 x 200 ReLU), same optimiser, same samples.  Reported: mean and std
of |f(x) - g(x)| over 10,000 test inputs, and -log(MAE) against samples seen.

    cntrain reproduce griewank --budget quick|paper --seeds K --out DIR
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .. import __version__
from ..baselines.supervised import train_supervised
from ..core.checkpoint import atomic_write_text, read_checkpoint, save_network
from ..tasks import griewank as task
from ..tasks.griewank import PAPER
from .common import (
    TEST_SEED,
    RunOptions,
    aggregate_seeds,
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

__all__ = ["GriewankConfig", "PAPER", "BUDGETS", "config_for", "run"]


@dataclass
class GriewankConfig(RunOptions):
    """Griewank experiment (paper Section 4.1, Table 1); defaults: the paper budget.

    ``--budget quick`` (<= 2 min on 2 CPU cores, `make demo`) swaps in the short preset
    (``BUDGETS``) before other flags apply."""

    out: Path = Path("runs/griewank")
    """Output folder for results.json, table.md, curves.png, config.json, checkpoints/."""
    seeds: int = 1
    """Number of independent seeds (seed, seed+1, ...); reports mean +- std across them."""
    hidden: tuple[int, ...] = (200, 200, 200)
    """Hidden layer widths (paper: three layers of 200 ReLU units)."""
    n_networks: int = 3
    """Networks trained together (paper: 3)."""
    batch_size: int = 256
    """Samples per step, for phi and CNT alike."""
    lr: float = 1e-3
    """Adam learning rate, shared by all networks."""
    lr_schedule: Literal["constant", "cosine"] = "constant"
    """constant (paper) or cosine decay to lr_final over max_steps."""
    lr_final: float = 1e-5
    """Final learning rate of the cosine schedule."""
    max_steps: int = 200_000
    """Step cap (samples seen = max_steps * batch_size)."""
    eval_every: int = 1000
    """Steps between validations."""
    patience: int | None = 20
    """Stop after this many validations without improvement of the mean score (None: never)."""
    input_scale: float = 1.0 / 600.0
    """Networks see x * input_scale (x in [-600, 600])."""
    selection: Literal["random", "best", "ensemble"] = "random"
    """Network kept for inference: random (paper), best (validation) or ensemble average."""
    n_val: int = 2000
    """Held-out validation inputs (stopping rule, best-parameter tracking, curves)."""
    n_test: int = 10_000
    """Test inputs for the table (paper: 10,000)."""


BUDGETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {"max_steps": 8000, "eval_every": 500, "patience": None},
}


def config_for(budget: str, **overrides: Any) -> GriewankConfig:
    """The preset of ``budget`` with ``overrides`` on top."""
    cfg: GriewankConfig = preset(GriewankConfig, BUDGETS, budget, **overrides)
    return cfg


def validate(cfg: GriewankConfig) -> None:
    """Check the configuration before any work (``ValueError`` naming the flag)."""
    require(cfg.budget, BUDGETS, [
        *training_checks(cfg),
        (cfg.seeds >= 1, "--seeds must be >= 1"),
        seed_check(cfg.seed, max(cfg.seeds, 1)),
        (cfg.n_val >= 1 and cfg.n_test >= 1, "--n-val and --n-test must be >= 1"),
        (cfg.input_scale != 0, "--input-scale must be non-zero"),
    ])


def run_seed(cfg: GriewankConfig, seed: int, out: Path) -> tuple[dict[str, dict[str, float]], dict[str, Any]]:
    """CNT, then phi on exactly the same batches: test-set rows and the curves' data.

    CNT stops by the configured rule (the plateau rule at the paper budget); phi then
    trains for the same number of steps, so both see the same samples (paper 4.1)."""
    t = task.task(cfg.hidden, cfg.input_scale, cfg.n_test, TEST_SEED)
    assert t.evaluate is not None
    x_val = t.inputs(cfg.n_val, derive_seed(seed, "val_inputs"))
    sched: dict[str, Any] = dict(lr=cfg.lr, batch_size=cfg.batch_size, seed=seed, lr_schedule=cfg.lr_schedule,
                                 lr_final=cfg.lr_final)
    ck_dir = out / "checkpoints"
    trainer = t.trainer(n_networks=cfg.n_networks, selection=cfg.selection, quiet=cfg.quiet,
                        schedule_steps=cfg.max_steps, log_dir=out / "tb" / f"cnt_seed{seed}",
                        task={"kind": "griewank"}, **sched)
    cnt_path = ck_dir / f"cnt_seed{seed}.pt"
    result = fit_resumable(trainer, t.sample, cnt_path, cfg.resume, cfg.eval_every * 5,
                           max_steps=cfg.max_steps, val_inputs=x_val, eval_every=cfg.eval_every,
                           patience=cfg.patience)
    phi_path = ck_dir / f"phi_seed{seed}.pt"
    if cfg.resume and phi_path.exists():
        saved = read_checkpoint(phi_path)
        phi_net, phi_hist, phi_wall = saved["inference"], saved["history"], saved["wall_s"]
    else:
        phi = train_supervised(t.make_network, t.sample, task.griewank, t.critic, quiet=cfg.quiet,
                               log_dir=out / "tb" / f"phi_seed{seed}", max_steps=result.steps,
                               schedule_steps=cfg.max_steps, val_inputs=x_val, eval_every=cfg.eval_every,
                               patience=None, **sched)
        phi_net, phi_hist, phi_wall = phi.network, phi.history.to_dict(), phi.wall_s
        save_network(phi_path, phi_net, kind="griewank", history=phi_hist, wall_s=phi_wall,
                     config=dataclasses.asdict(cfg))
    rows = {"phi": t.evaluate(phi_net)}
    for i, net in enumerate(result.networks):
        rows[f"theta{i + 1}"] = t.evaluate(net)
    if cfg.selection == "ensemble":
        rows["ensemble_average"] = t.evaluate(result.network)
    curves = {"phi": (phi_hist["samples"], neg_log_error(phi_hist["val_score"], 0))}
    h = result.history
    for i in range(cfg.n_networks):
        curves[f"theta{i + 1}"] = (h.samples, neg_log_error(h.val_score, i))
    info = {"phi_wall_s": phi_wall, "cnt_wall_s": result.wall_s, "cnt_stop": result.stop_reason,
            "phi_samples": phi_hist["samples"][-1], "cnt_samples": result.samples_seen,
            "chosen": f"theta{result.chosen + 1}", "collapses": result.collapses, "curves": curves}
    return rows, info


def run(cfg: GriewankConfig) -> dict[str, Any]:
    """Run the experiment and write its files into ``cfg.out``; returns results.json's content."""
    validate(cfg)
    per_seed, infos = [], []
    with output_folder(cfg) as t0:
        for k in range(cfg.seeds):
            rows, info = run_seed(cfg, cfg.seed + k, cfg.out)
            per_seed.append(rows)
            infos.append(info)
        return _report(cfg, aggregate_seeds(per_seed), infos, time.perf_counter() - t0)


def _report(cfg: GriewankConfig, rows: dict[str, dict[str, Any]], infos: list[dict[str, Any]],
            wall: float) -> dict[str, Any]:
    """Write results.json, table.md and curves.png; returns results.json's content."""
    ratios = {k: rows[k]["mean"] / rows["phi"]["mean"] for k in rows if k != "phi"}
    results: dict[str, Any] = {
        "experiment": "griewank", "budget": cfg.budget, "metric": "absolute error |f(x) - g(x)|",
        "unit": "f units", "rows": rows, "paper": PAPER, "wall_s": wall, "config": cfg,
        "cntrain_version": __version__, "machine": machine(),
        "runs": infos,  # per seed: wall times, stop reason, samples, chosen network, collapses,
        # and the curves' data: label -> [samples seen, -log(validation MAE)]
        "ratio_to_phi": ratios,
    }
    labels = {"phi": "phi (supervised)", **{f"theta{i + 1}": f"theta_{i + 1} (CNT)"
                                            for i in range(cfg.n_networks)}}
    if cfg.selection == "ensemble":
        labels["ensemble_average"] = f"CNT, output average of the {cfg.n_networks}"
    notes = [
        f"budget `{cfg.budget}`, {cfg.seeds} seed(s), {cfg.n_test} test inputs x ~ U[-600, 600]; "
        f"wall {wall:.0f} s; samples seen per seed: phi {infos[0]['phi_samples']}, "
        f"CNT {infos[0]['cnt_samples']}; kept for inference ({cfg.selection}): {infos[0]['chosen']}"
        + (" (the average's row)" if cfg.selection == "ensemble" else "") + ".",
        "ours std = standard deviation of |f(x) - g(x)| over the test inputs; the paper does not "
        "say what its std is taken over.",
        "A model that learns the x^2/4000 trend but not the cos ripple scores 2/pi = 0.637.",
        "Ratios to phi: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items()),
    ]
    table = markdown_table("Griewank (paper Table 1): mean absolute error", rows, PAPER, labels,
                           "abs. error", notes=notes)
    plot_curves(cfg.out / "curves.png", infos[0]["curves"], "samples seen", "-log(validation MAE)",
                f"Griewank, seed {cfg.seed} (paper Figure 3)",
                references={"paper phi (MAE 0.125)": -math.log(PAPER["phi"]["mean"]),
                            "trend only, no ripple (MAE 2/pi)": -math.log(task.mean_abs_ripple())})
    atomic_write_text(cfg.out / "table.md", table)
    write_json(cfg.out / "results.json", results)
    return results
