"""``cntrain compare TASK``: CNT against evolution strategies, REINFORCE and the gradient oracle on
the same network, critic and budget of critic evaluations (issue 29; protocol in docs/compare.md).

    cntrain compare arm --methods cnt,pgpe,snes --budget quick --seeds 2 --out runs/compare-arm

Per method and seed: train on the budget (:mod:`cntrain.compare_methods`), score the
best-validated network on the task's test set; then rows over seeds, ``results.json``,
``table.md``, ``curves_evals.png`` and ``curves_wall.png`` (:mod:`cntrain.compare_report`).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

import torch

from ._extras import require_extra
from .core.checkpoint import atomic_write_text

__all__ = ["TUNE_SEED", "main", "parse", "run"]

TUNE_SEED = 99
"""Training seed of the tuning runs (apart from the reported seeds 0..K-1)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"cntrain: error: {message}\n")
        raise SystemExit(2)


def _parser() -> _Parser:
    from .compare_methods import METHODS
    from .compare_tasks import TASKS

    p = _Parser(prog="cntrain compare", description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("task", help=f"one of: {', '.join(TASKS)}")
    p.add_argument("--methods", nargs="+", default=["all"],
                   help=f"methods (comma or space separated) from: {', '.join(METHODS)}; default all")
    p.add_argument("--budget", default="quick", help="quick | paper (critic evaluations: docs/compare.md)")
    p.add_argument("--budget-evals", type=int, default=None, help="override the budget in critic evaluations")
    p.add_argument("--seeds", type=int, default=3, help="training seeds seed..seed+K-1 (protocol: >= 3)")
    p.add_argument("--seed", type=int, default=0, help="first training seed")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/compare-TASK)")
    p.add_argument("--tune", action="store_true",
                   help=f"tune every method's grid on seed {TUNE_SEED} first (else its saved defaults)")
    p.add_argument("--n-val", type=int, default=2000, help="validation inputs per seed")
    p.add_argument("--points", type=int, default=20, help="validation measurements per run")
    p.add_argument("--threads", type=int, default=1, help="torch threads (protocol: 1)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def parse(argv: list[str]) -> argparse.Namespace:
    """Parse and check the arguments (``SystemExit(2)`` with one ``cntrain: error:`` line)."""
    from .compare_methods import DEFAULT_METHODS, METHODS, SB3
    from .compare_tasks import TASKS, build

    p = _parser()
    args = p.parse_args(argv)
    if args.task not in TASKS:
        p.error(f"unknown task {args.task!r}; choose one of {', '.join(TASKS)}")
    methods = [m for chunk in args.methods for m in chunk.split(",") if m]
    methods = list(DEFAULT_METHODS) if methods == ["all"] else methods
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods or len(set(methods)) != len(methods):
        p.error(f"--methods: unknown or repeated {bad or methods}; choose from {', '.join(METHODS)}")
    if args.budget not in ("quick", "paper"):
        p.error(f"--budget must be quick or paper, got {args.budget!r}")
    for flag, value in (("--seeds", args.seeds), ("--n-val", args.n_val), ("--points", args.points),
                        ("--threads", args.threads), ("--budget-evals", args.budget_evals or 1)):
        if value < 1:
            p.error(f"{flag} must be >= 1, got {value}")
    ct = build(args.task)
    if "oracle" in methods and not ct.differentiable:
        methods.remove("oracle")
    if not ct.sb3 and any(m in SB3 for m in methods):
        p.error(f"--methods: {', '.join(m for m in methods if m in SB3)} need an environment; "
                f"{args.task} has none (pendulum has)")
    args.methods, args.compare_task = methods, ct
    args.out = args.out or Path(f"runs/compare-{args.task}")
    return args


def _log(args: argparse.Namespace, msg: str) -> None:
    if not args.quiet:
        print(msg, flush=True)


def run(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """Train every method on every seed and write the results into ``args.out``."""
    from .compare_methods import GRIDS, PEERS, default_settings, run_method, tune
    from .compare_report import aggregate, plot, results, table
    from .experiments.common import derive_seed, machine, write_json

    ct = args.compare_task
    budget = args.budget_evals or ct.budget(args.budget)
    tuning: dict[str, Any] = {}
    chosen: dict[str, Any] = {m: default_settings(ct.task.name, m) for m in args.methods}
    if args.tune:
        x_tune = ct.validation_inputs(args.n_val, derive_seed(TUNE_SEED, "val_inputs"))
        for m in args.methods:
            if GRIDS.get(m):
                chosen[m], tried = tune(ct, m, budget, TUNE_SEED, x_tune, lambda s: _log(args, s))
                tuning[m] = {"chosen": dataclasses.asdict(chosen[m]), "tried": tried}
    rows: dict[str, Any] = {}
    for m in args.methods:
        runs, finals = [], []
        for seed in range(args.seed, args.seed + args.seeds):
            x_val = ct.validation_inputs(args.n_val, derive_seed(seed, "val_inputs"))
            r = run_method(ct, m, budget, seed, x_val, chosen[m], args.points)
            runs.append(r)
            finals.append(r.test_error if r.test_error is not None else ct.test_error(r.network))
            val = ct.val_error(r.network, x_val) if r.curve else math.nan
            sign = -1.0 if ct.higher_is_better else 1.0  # the log shows the metric itself
            _log(args, f"{m} seed {seed}: test {sign * finals[-1]:.4g}, val {sign * val:.4g}, {r.evals:,} "
                       f"evals, {r.wall_s:.1f} s")
        s = chosen[m]
        rows[m] = aggregate(runs, finals, dataclasses.asdict(s) if s is not None else ct.recipe)
    name = args.budget if args.budget_evals is None else "custom"  # --budget-evals: no preset
    res = results(ct.task.name, name, budget, ct.metric, rows, PEERS, higher_is_better=ct.higher_is_better,
                  seeds=args.seeds,
                  tuning=tuning or "saved defaults (compare_methods.DEFAULTS)", machine=machine(),
                  command=command)
    write_json(args.out / "results.json", res)
    atomic_write_text(args.out / "table.md", table(res, command))
    title = f"{ct.task.name}: {budget:,} critic evaluations, {args.seeds} seeds"
    ylabel = f"validation {'minus ' if ct.higher_is_better else ''}{ct.metric}"
    plot(args.out / "curves_evals.png", rows, "evals", title, ylabel)
    plot(args.out / "curves_wall.png", rows, "wall", title, ylabel)
    return res


def main(argv: list[str]) -> int:
    """``cntrain compare ...`` (``argv`` without ``compare``); returns the exit code."""
    from .baselines.es import ALGORITHMS
    from .experiments.common import prepare_out

    args = parse(argv)
    if any(m in ALGORITHMS or m == "cnt_snes" for m in args.methods):
        require_extra("evotorch", "peers", "cntrain compare --methods " + ",".join(args.methods))
        logging.getLogger("evotorch").setLevel(logging.WARNING)
    if any(m in ("ddpg", "td3", "sac") for m in args.methods):
        require_extra("stable_baselines3", "paper", "cntrain compare --methods " + ",".join(args.methods))
    try:
        created = prepare_out(args.out, args.overwrite, False)
    except (FileExistsError, ValueError) as exc:
        sys.stderr.write(f"cntrain: error: {exc}\n")
        return 2
    threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    try:
        run(args, "cntrain compare " + " ".join(argv))
    except Exception:
        if created:
            shutil.rmtree(args.out, ignore_errors=True)
        raise
    finally:
        torch.set_num_threads(threads)
    _log(args, f"wrote {args.out} in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
