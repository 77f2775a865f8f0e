"""``cntrain compare TASK``: CNT against evolution strategies, REINFORCE and the gradient oracle on
the same network, critic and budget of critic evaluations (issue 29; protocol in docs/compare.md).

    cntrain compare arm --methods cnt,pgpe,snes --budget quick --seeds 2 --out runs/compare-arm

Per method and seed: train on the budget (:mod:`cntrain.compare_methods`), score the
best-validated network on the task's test set; then rows over seeds, ``results.json``,
``table.md``, ``curves_evals.png`` and ``curves_wall.png`` (:mod:`cntrain.compare_report`).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import dataclasses
import logging
import math
import multiprocessing
import shlex
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import torch

from ._extras import require_extra
from .compare_core import MethodRun

if TYPE_CHECKING:
    from .compare_tasks import CompareTask

__all__ = ["TUNE_SEED", "main", "one_run", "parse", "run"]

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
    p.add_argument("--set", action="append", default=[], metavar="METHOD.FIELD=VALUE", dest="sets",
                   help="run METHOD with FIELD of its saved setting replaced (repeatable; e.g. "
                        "snes.stdev_init=0.1, cnt.batch_factor=0.25); not with --tune")
    p.add_argument("--n-val", type=int, default=2000, help="validation inputs per seed")
    p.add_argument("--points", type=int, default=20, help="validation measurements per run")
    p.add_argument("--threads", type=int, default=1, help="torch threads per run (protocol: 1)")
    p.add_argument("--jobs", type=int, default=1,
                   help="(method, seed) runs at once, each in its own process (protocol: 1; more share "
                        "the machine's cores, and every wall time then includes that sharing)")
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
                        ("--threads", args.threads), ("--jobs", args.jobs),
                        ("--budget-evals", args.budget_evals or 1)):
        if value < 1:
            p.error(f"{flag} must be >= 1, got {value}")
    ct = build(args.task)
    if "oracle" in methods and not ct.differentiable:
        methods.remove("oracle")
    if not ct.sb3 and any(m in SB3 for m in methods):
        p.error(f"--methods: {', '.join(m for m in methods if m in SB3)} need an environment; "
                f"{args.task} has none (pendulum has)")
    try:
        args.overrides = _overrides(args.sets, ct, methods, args.budget_evals or ct.budget(args.budget))
    except ValueError as exc:
        p.error(f"--set: {exc}")
    if args.overrides and args.tune:
        p.error("--set and --tune: a set method is not tuned; run one or the other")
    args.methods, args.compare_task = methods, ct
    args.out = args.out or Path(f"runs/compare-{args.task}")
    return args


def _overrides(sets: list[str], ct: CompareTask, methods: list[str], budget: int) -> dict[str, Any]:
    """``METHOD.FIELD=VALUE`` items -> ``{method: its saved setting with those fields replaced}``
    (``ValueError`` naming the item that is malformed, of a method not run, given twice, out of
    range, or too large for one step or generation of the ``budget``)."""
    from .compare_methods import default_settings

    out: dict[str, Any] = {}
    seen: set[str] = set()
    for item in sets:
        name, eq, text = item.partition("=")
        method, dot, key = name.partition(".")
        if not (eq and dot and key and text):
            raise ValueError(f"{item!r} is not METHOD.FIELD=VALUE")
        if method not in methods:
            raise ValueError(f"{item!r}: {method!r} is not among --methods")
        if name in seen:
            raise ValueError(f"{item!r}: {name} is given twice")
        seen.add(name)
        base = out.get(method, default_settings(ct.task.name, method))
        fields = {f.name: f for f in dataclasses.fields(base)} if base is not None else {}
        if method in ("cem", "cmaes"):
            fields.pop("center_lr", None)  # they have no centre learning rate
        if key not in fields:
            have = "fields " + ", ".join(fields) if fields else "no settings"
            raise ValueError(f"{item!r}: {method} has {have}")
        field = fields[key]
        value = _value(item, key, text, str(field.type), zero_ok=field.default == 0)
        out[method] = dataclasses.replace(base, **{key: value})  # type: ignore
        _fits(item, method, out[method], ct, budget)
    return out


def _value(item: str, key: str, text: str, annotation: str, zero_ok: bool = False) -> int | float | None:
    """``text`` as the field's type (``int``, ``float``, ``float | None``), finite and > 0 (>= 0
    with ``zero_ok``: for a field whose default, 0, is off, e.g. CNT's ``explore_sigma``)."""
    integer, nullable = annotation.startswith("int"), "None" in annotation
    if nullable and text.lower() == "none":
        return None
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        kind = ("an integer" if integer else "a number") + (" or none" if nullable else "")
        raise ValueError(f"{item!r}: {key} takes {kind}") from None
    if not (math.isfinite(value) and (value >= 0 if zero_ok else value > 0)):
        raise ValueError(f"{item!r}: {key} must be a finite number {'>=' if zero_ok else '>'} 0")
    return value


def _fits(item: str, method: str, setting: Any, ct: CompareTask, budget: int) -> None:
    """A set ``setting`` that cannot run (the trainers' own checks) or whose one step or
    generation is more than the ``budget`` (``ValueError`` naming ``item``)."""
    from .compare_methods import CNTSettings, check_method_settings, cnt_recipe

    try:
        check_method_settings(method, setting)
    except ValueError as exc:
        raise ValueError(f"{item!r}: {exc}") from None
    if isinstance(setting, CNTSettings):
        rows = (3 if method == "cnt" else 5) * int(cnt_recipe(ct, setting)["batch_size"])
    else:  # an ES generation or a REINFORCE step
        rows = getattr(setting, "popsize", 1) * setting.batch
    if rows > budget:
        raise ValueError(f"{item!r}: one step of {method} scores {rows:,} outputs, more than the budget "
                         f"of {budget:,} evaluations; lower it or raise --budget-evals")


def _log(args: argparse.Namespace, msg: str) -> None:
    if not args.quiet:
        print(msg, flush=True)


def one_run(task: str | CompareTask, method: str, budget: int, seed: int, n_val: int, settings: Any,
            points: int, threads: int) -> Done:
    """Train ``method`` on ``seed`` (validation inputs of that seed); returns the run (its network
    dropped), its test error and its final validation error (NaN without a curve).  ``task`` is a
    name where this runs in a worker process of ``--jobs``."""
    from .compare_methods import run_method
    from .compare_tasks import build
    from .experiments.common import derive_seed

    torch.set_num_threads(threads)
    _need_peers([method])
    ct = build(task) if isinstance(task, str) else task
    x_val = ct.validation_inputs(n_val, derive_seed(seed, "val_inputs"))
    r = run_method(ct, method, budget, seed, x_val, settings, points)
    final = r.test_error if r.test_error is not None else ct.test_error(r.network)
    val = ct.val_error(r.network, x_val) if r.curve else math.nan
    return dataclasses.replace(r, network=torch.nn.Identity()), final, val


Done = tuple[MethodRun, float, float]
"""A finished run: the run (no network), its test error, its final validation error."""


def _runs(args: argparse.Namespace, pool: concurrent.futures.Executor | None,
          todo: list[tuple[str, int, Any]],
          budget: int, log: Callable[[str, int, Any, Done], None]) -> list[Done]:
    """:func:`one_run` of every ``(method, seed, settings)``, in order, here or on ``pool``'s
    worker processes; ``log`` gets each result as soon as it and those before it are in."""
    ct = args.compare_task
    runs: list[Done] = []
    if pool is None:
        for m, seed, s in todo:
            runs.append(one_run(ct, m, budget, seed, args.n_val, s, args.points, args.threads))
            log(m, seed, s, runs[-1])
        return runs
    futures = [pool.submit(one_run, ct.task.name, m, budget, seed, args.n_val, s, args.points, args.threads)
               for m, seed, s in todo]
    try:
        for (m, seed, s), f in zip(todo, futures, strict=True):
            runs.append(f.result())
            log(m, seed, s, runs[-1])
    except BaseException:  # an error or Ctrl-C: the runs still going are not waited for
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        raise
    return runs


def _train_all(args: argparse.Namespace, pool: concurrent.futures.Executor | None, budget: int,
               chosen: dict[str, Any], tuning: dict[str, Any]) -> dict[str, Any]:
    """``--tune`` (filling ``chosen`` and ``tuning``), then every method on every seed: the rows."""
    from .compare_methods import GRIDS, settings_record
    from .compare_report import aggregate

    ct = args.compare_task
    sign = -1.0 if ct.higher_is_better else 1.0  # the log shows the metric itself
    if args.tune:  # every method's grid on the tuning seed; the lowest final validation error wins
        grid = [(m, TUNE_SEED, s) for m in args.methods for s in GRIDS.get(m, [])]

        def log_try(m: str, seed: int, s: Any, done: Done) -> None:
            _log(args, f"  tune {m} {s}: val {sign * done[2]:.4g} ({done[0].wall_s:.1f} s)")

        for (m, _, s), (r, _, val) in zip(grid, _runs(args, pool, grid, budget, log_try), strict=True):
            tried = tuning.setdefault(m, {"chosen": None, "tried": []})["tried"]
            tried.append({"settings": vars(s), "val_error": val, "wall_s": r.wall_s})
            if val < min((t["val_error"] for t in tried[:-1]), default=math.inf):  # ties: the first
                chosen[m], tuning[m]["chosen"] = s, vars(s)
    todo = [(m, seed, chosen[m]) for m in args.methods for seed in range(args.seed, args.seed + args.seeds)]

    def log_run(m: str, seed: int, s: Any, done: Done) -> None:
        r, final, val = done
        _log(args, f"{m} seed {seed}: test {sign * final:.4g}, val {sign * val:.4g}, {r.evals:,} evals, "
                   f"{r.wall_s:.1f} s")

    done = _runs(args, pool, todo, budget, log_run)
    rows: dict[str, Any] = {}
    for m in args.methods:
        mine = [d for (name, _, _), d in zip(todo, done, strict=True) if name == m]
        s = chosen[m]
        rows[m] = aggregate([d[0] for d in mine], [d[1] for d in mine], settings_record(ct, s))
        rows[m]["seeds"] = list(range(args.seed, args.seed + args.seeds))  # what compare-merge joins by
    return rows


def run(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """Train every method on every seed and write the results into ``args.out``."""
    from .compare_methods import PEERS, default_settings
    from .compare_report import results, write_folder
    from .experiments.common import machine

    ct = args.compare_task
    budget = args.budget_evals or ct.budget(args.budget)
    tuning: dict[str, Any] = {}
    chosen: dict[str, Any] = {m: args.overrides.get(m, default_settings(ct.task.name, m))
                              for m in args.methods}
    with contextlib.ExitStack() as stack:  # --jobs: one pool of fresh interpreters for every run
        pool = None if args.jobs == 1 else stack.enter_context(concurrent.futures.ProcessPoolExecutor(
            args.jobs, mp_context=multiprocessing.get_context("spawn")))
        rows = _train_all(args, pool, budget, chosen, tuning)
    name = args.budget if args.budget_evals is None else "custom"  # --budget-evals: no preset
    res = results(ct.task.name, name, budget, ct.metric, rows, PEERS, higher_is_better=ct.higher_is_better,
                  seeds=args.seeds,
                  tuning=tuning or "; ".join([*(f"--set {x}" for x in args.sets),
                                              ("otherwise " if args.sets else "") + "saved defaults "
                                              "(compare_methods.DEFAULTS, else FALLBACK)"]),
                  machine=machine(),
                  command=command)
    res["jobs"], res["points"], res["n_val"] = args.jobs, args.points, args.n_val
    write_folder(args.out, res, f"{ct.task.name}: {budget:,} critic evaluations, {args.seeds} seeds")
    return res


def _need_peers(methods: list[str]) -> None:
    """Import EvoTorch where ``methods`` need it (a missing extra: one line), then quiet its
    loggers (its import sets them up, so this must come after it)."""
    from .baselines.es import ALGORITHMS

    if any(m in ALGORITHMS or m == "cnt_snes" for m in methods):
        require_extra("evotorch", "peers", "cntrain compare --methods " + ",".join(methods))
        logging.getLogger("evotorch").setLevel(logging.WARNING)


def main(argv: list[str]) -> int:
    """``cntrain compare ...`` (``argv`` without ``compare``); returns the exit code."""
    from .experiments.common import prepare_out

    args = parse(argv)
    _need_peers(args.methods)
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
        run(args, shlex.join(["cntrain", "compare", *argv]))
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
