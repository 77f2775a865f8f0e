"""``cntrain sweep EXPERIMENT``: a grid of settings times seeds, each (setting, seed) one Ray Tune trial.

    cntrain sweep griewank --budget quick --seeds 2 --set lr=1e-3,3e-4 --out runs/sweep-griewank

``--set KEY=V1,V2`` names config fields of the experiment (``cntrain reproduce EXPERIMENT --help``;
nested fields by dotted keys; tuples as ``'[200,200],[64,64]'``); the grid is their product.  Every
trial runs the experiment in-process in a Tune worker with one thread and writes its own folder
``DIR/trials/<key=value,...>-seed<S>/`` (results.json, table.md, ...); ``DIR/table.md`` holds mean
+- std across seeds per setting and ``DIR/sweep.json`` everything, with the best setting.  A trial
is finished when its results.json exists and was made with the same config: rerun after a crash
or a kill, the same command runs only the others.  Ray's files go to ``DIR/ray`` and a temp dir.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn

from ._extras import require_extra
from .core.checkpoint import atomic_write_text
from .experiments import EXPERIMENTS, load_experiment
from .experiments.common import MARKER, machine, write_json
from .sweep_grid import Trial, parse_sets, plan
from .sweep_report import OBJECTIVES, aggregate, table

__all__ = ["main", "run_on_ray", "run_trial"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise ValueError(f"cntrain sweep: {message}")


def _parser() -> _Parser:
    p = _Parser(prog="cntrain sweep", description="a grid of --set values x seeds, each (setting, seed) one "
                "Ray Tune trial; the same command run again skips finished trials (docs/sweep.md)",
                epilog="example: cntrain sweep griewank --budget quick --seeds 2 --set lr=1e-3,3e-4 "
                "'hidden=[200,200],[64,64,64]'")
    p.add_argument("experiment", help=f"one of: {', '.join(EXPERIMENTS)}")
    p.add_argument("--budget", default="quick", help="preset every trial starts from: quick | paper")
    p.add_argument("--seeds", type=int, default=1, help="seeds seed..seed+K-1 per setting")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--set", dest="sets", nargs="+", action="extend", default=[], metavar="KEY=V1,V2",
                   help="config field and its values (repeatable; the grid is the product)")
    p.add_argument("--out", type=Path, default=None, help="sweep folder (default runs/sweep-EXPERIMENT)")
    p.add_argument("--concurrency", type=int, default=None, help="trials at once (default: CPU cores)")
    p.add_argument("--objective", default=None, help="ROW.FIELD of results.json ranking the settings "
                   "(ROW may be a pattern, averaged; default per experiment, e.g. griewank theta*.mean)")
    p.add_argument("--mode", choices=["min", "max"], default=None, help="lower or higher objective is better")
    return p


def run_trial(experiment: str, cfg: Any) -> dict[str, Any]:
    """Run one trial in this process on one thread (what every Tune worker calls)."""
    import torch

    torch.set_num_threads(1)
    results = load_experiment(experiment).run(cfg)
    return {"wall_s": float(results.get("wall_s", 0.0))}


@contextlib.contextmanager
def _env(**values: str) -> Iterator[None]:
    """Environment variables set for the Ray processes this process starts (restored afterwards)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_on_ray(experiment: str, trials: list[Trial], out: Path, concurrency: int,
               log: Any) -> dict[str, str]:
    """Run ``trials`` as Ray Tune trials (a local Ray of ``concurrency`` CPUs, one CPU and one thread
    per trial); returns trial name -> one-line error for those that failed."""
    with _env(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", RAY_CHDIR_TO_TRIAL_DIR="0",
              RAY_USAGE_STATS_ENABLED="0", RAY_AIR_NEW_OUTPUT="0", TUNE_DISABLE_AUTO_CALLBACK_LOGGERS="1"):
        ray = require_extra("ray", "ray", "cntrain sweep")
        tune = require_extra("ray.tune", "ray", "cntrain sweep")
        configs = {t.name: t.cfg for t in trials}
        done = [0]

        class _Log(tune.Callback):  # type: ignore[misc,name-defined]
            def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
                done[0] += 1
                log(f"trial {trial.config['trial']}: finished ({done[0]}/{len(configs)})")

            def on_trial_error(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
                log(f"trial {trial.config['trial']}: failed")

        def trainable(config: dict[str, Any]) -> None:
            tune.report(run_trial(experiment, configs[config["trial"]]))

        tmp = tempfile.mkdtemp(prefix="cntrain-ray-")  # short: Ray's socket paths must fit 107 bytes
        try:
            ray.init(address="local", num_cpus=concurrency, include_dashboard=False, _temp_dir=tmp,
                     log_to_driver=False, logging_level="ERROR")  # a new local Ray, even with RAY_ADDRESS set
            run_config = tune.RunConfig(storage_path=str((out / "ray").absolute()), verbose=0,
                                        name=time.strftime("tune-%Y%m%d-%H%M%S"), callbacks=[_Log()],
                                        failure_config=tune.FailureConfig(max_failures=0))
            tune_config = tune.TuneConfig(max_concurrent_trials=concurrency, reuse_actors=True,
                                          trial_dirname_creator=lambda t: t.config["trial"])
            tuner = tune.Tuner(tune.with_resources(trainable, {"cpu": 1}), tune_config=tune_config,
                               param_space={"trial": tune.grid_search(list(configs))}, run_config=run_config)
            tune_log = logging.getLogger("ray.tune")
            level, tune_log.level = tune_log.level, logging.CRITICAL  # a trial's traceback: its error.txt
            try:
                with _own_signal_handlers():
                    grid = tuner.fit()
            finally:
                tune_log.setLevel(level)
            errors = {r.config["trial"]: f"{str(r.error).strip().splitlines()[-1]} (traceback: "
                      f"{Path(r.path) / 'error.txt'})" for r in grid if r.error is not None and r.config}
        finally:
            ray.shutdown()
            shutil.rmtree(tmp, ignore_errors=True)  # the temp dir made above
    return errors


@contextlib.contextmanager
def _own_signal_handlers() -> Iterator[None]:
    """Puts back the SIGINT and SIGUSR1 handlers that Tune's ``fit`` replaces and leaves behind (its
    SIGINT handler swallows the next Ctrl-C after the sweep, e.g. while the table is written)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signums = [signal.SIGINT] + ([signal.SIGUSR1] if hasattr(signal, "SIGUSR1") else [])
    saved = {n: signal.getsignal(n) for n in signums}
    try:
        yield
    finally:
        for n, handler in saved.items():
            if handler is not None:  # None: installed outside Python, cannot be put back from here
                signal.signal(n, handler)


def _objective(name: str, given: str | None, mode: str | None) -> tuple[str, str]:
    default = OBJECTIVES.get(name, ("theta*.mean", "min"))
    objective, chosen = given or default[0], mode or default[1]
    if "." not in objective:
        raise ValueError(f"--objective {objective!r}: write ROW.FIELD, e.g. {default[0]}")
    return objective, chosen


def main(argv: list[str]) -> int:
    """``cntrain sweep ...`` (``argv`` without ``sweep``); returns the exit code."""
    ns = _parser().parse_args(argv)
    exp = load_experiment(ns.experiment)
    if ns.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {ns.seeds}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    concurrency = cores if ns.concurrency is None else ns.concurrency
    if concurrency < 1:
        raise ValueError(f"--concurrency must be >= 1, got {concurrency}")
    out: Path = ns.out or Path(f"runs/sweep-{ns.experiment}")
    objective, mode = _objective(ns.experiment, ns.objective, ns.mode)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MARKER).is_file())):
        raise ValueError(f"--out {str(out)!r} exists and holds no cntrain sweep; choose another --out")
    grid = parse_sets(exp, ns.sets)
    trials = plan(exp, ns.budget, ns.seeds, ns.seed, grid, out)
    require_extra("ray.tune", "ray", "cntrain sweep")
    (out / "trials").mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by cntrain sweep\n")

    def log(line: str) -> None:
        print(f"cntrain sweep: {line}", file=sys.stderr, flush=True)
        with (out / "sweep.log").open("a") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n")

    t0 = time.perf_counter()
    todo = [t for t in trials if t.status != "finished"]
    for t in trials:
        log(f"trial {t.name}: " + {"finished": "skipped (finished: results.json of the same config)",
                                    "new": "to run", "restart": "to run again (unfinished folder)",
                                    "resume": "to resume from its checkpoints"}[t.status])
        t.cfg = dataclasses.replace(t.cfg, overwrite=t.status == "restart", resume=t.status == "resume")
    errors = run_on_ray(exp.name, todo, out, min(concurrency, len(todo)), log) if todo else {}
    agg = aggregate(trials, objective, mode)
    seeds = list(range(ns.seed, ns.seed + ns.seeds))
    text = table(exp.name, ns.budget, seeds, grid, agg)
    atomic_write_text(out / "table.md", text)
    unfinished = [t["name"] for s in agg["settings"].values() for t in s["trials"] if not t["finished"]]
    write_json(out / "sweep.json", {
        "experiment": exp.name, "budget": ns.budget, "seeds": seeds, "grid": grid, **agg,
        "ran": [t.name for t in todo if t.name not in unfinished],
        "skipped": [t.name for t in trials if t.status == "finished"],
        "errors": errors, "unfinished": unfinished, "concurrency": concurrency,
        "wall_s": time.perf_counter() - t0, "machine": machine()})
    print(text)
    log(f"{len(trials) - len(todo)} skipped, {len(todo) - len(unfinished)} run, {len(unfinished)} unfinished"
        + (" (the same command run again retries them)" if unfinished else "")
        + f"; best: {agg['best']}; table: {out / 'table.md'}  wall: {time.perf_counter() - t0:.1f} s")
    for name, err in errors.items():
        log(f"trial {name} failed: {err}")
    rows = {r for s in agg["settings"].values() for r in s["rows"]}
    if rows and not any(s["objective"] for s in agg["settings"].values()):
        log(f"--objective {objective} matches no row.field of results.json; rows: {', '.join(sorted(rows))}")
    return 1 if unfinished else 0
