"""Command line: ``cntrain reproduce <experiment>``, ``cntrain eval pendulum``, ``cntrain bench <what>``,
``cntrain ik solve``, ``cntrain convert OLD NEW --trust``, ``cntrain compare TASK``, ``cntrain compare-merge
DIR ... --out OUT``, ``cntrain sweep EXPERIMENT``.

Experiment flags are generated from the experiment's config dataclass (tyro, in the ``paper``
extra); ``--budget`` (and, where the experiment has named recipes, ``--recipe``) picks the preset
the other flags start from.  Bad arguments and a missing optional dependency exit with status 2 and
a one-line message; Ctrl-C saves a checkpoint and exits 130.  Experiments, tyro and the task
modules are imported only by the command that needs them, so ``cntrain --help`` costs little more
than importing torch.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from . import __version__
from ._extras import MissingExtraError, extra_for, require_extra
from .core.checkpoint import atomic_write_text
from .experiments import EXPERIMENTS, load_experiment

__all__ = ["main"]


def _flag(args: Sequence[str], flag: str, default: str) -> str:
    """The value of ``flag`` in ``args`` (``--flag V`` or ``--flag=V``; the last wins), else ``default``."""
    value = default
    for i, a in enumerate(args):
        if a == flag and i + 1 < len(args):
            value = args[i + 1]
        elif a.startswith(flag + "="):
            value = a.split("=", 1)[1]
    return value


def _split_lists(args: list[str]) -> list[str]:
    """``--episodes 100,10000`` / ``--sizes=200,1000`` -> space-separated values (tyro's
    tuple syntax): comma lists of numbers, as the docs write them."""
    number_list = r"[0-9.eE+-]+(,[0-9.eE+-]+)+"
    out: list[str] = []
    for a in args:
        flag, eq, value = a.partition("=")
        if not a.startswith("-") and re.fullmatch(number_list, a):
            out += a.split(",")
        elif a.startswith("--") and eq and re.fullmatch(number_list, value):
            out += [flag, *value.split(",")]
        else:
            out.append(a)
    return out


def _parse(tyro: ModuleType, cls: type, args: list[str], default: Any, prog: str) -> Any:
    """tyro parsing, with its boxed error messages turned into one line (exit 2)."""
    args = _split_lists(args)
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(
                cls, args=args, default=default, prog=prog, description=(cls.__doc__ or "").split("\n")[0]
            )
    except SystemExit as exc:
        if exc.code in (0, None):
            raise
        # tyro draws a box: a title line, then the message (unicode or ASCII borders)
        lines = [ln.strip(" │╭╰╮╯─|+-") for ln in captured.getvalue().splitlines()]
        lines = [ln for ln in lines if any(ch.isalpha() for ch in ln)]
        detail = lines[1] if len(lines) > 1 else (lines[0] if lines else "invalid arguments")
        raise ValueError(f"{detail} (see {prog} --help)") from None


def _experiment_list() -> str:
    """The registered experiments with their one-line summaries."""
    width = max(len(name) for name in EXPERIMENTS)
    rows = [f"  {name:<{width}}  {summary}" for name, (_, _, summary) in EXPERIMENTS.items()]
    return "experiments:\n" + "\n".join(rows)


REPRODUCE_USAGE = "usage: cntrain reproduce EXPERIMENT [--budget quick|paper] [FLAGS]"


def _reproduce_help() -> str:
    return (f"{REPRODUCE_USAGE}\n\nRun one of the paper's experiments and write results.json, "
            f"table.md and plots into --out.\n\n{_experiment_list()}\n\n"
            "The flags of one experiment: cntrain reproduce EXPERIMENT --help")


def _interrupted(cfg: Any, detail: str, args: list[str]) -> str:
    """The one line printed on Ctrl-C: where the run was saved and how to continue it."""
    saved = re.match(r"checkpoint saved to (.+)", detail)
    if hasattr(cfg, "resume") and (saved or not detail):
        where = f" from {saved.group(1)}" if saved else ""
        flag = "--resume in place of --overwrite" if "--overwrite" in args else "--resume"
        return f"cntrain: interrupted; rerun the same command with {flag} to continue{where}"
    return f"cntrain: interrupted ({detail or 'no checkpoint yet'})"


def _reproduce(name: str, args: list[str]) -> int:
    tyro = require_extra("tyro", "paper", "cntrain reproduce")
    exp = load_experiment(name)
    base = exp.config()
    # presets the other flags start from: the budget, then (where it has them) a named recipe
    recipe = {"recipe": _flag(args, "--recipe", base.recipe)} if hasattr(base, "recipe") else {}
    default = exp.config_for(_flag(args, "--budget", base.budget), **recipe)
    cfg = _parse(tyro, exp.config, args, default, f"cntrain reproduce {name}")
    try:
        results = exp.run(cfg)
    except KeyboardInterrupt as exc:
        print(_interrupted(cfg, str(exc), args), file=sys.stderr)
        return 130
    out = Path(cfg.out)
    print((out / "table.md").read_text())
    print(f"results: {out / 'results.json'}  plots: {out}/*.png  wall: {results['wall_s']:.1f} s")
    return 0


def _kinematics_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--urdf", default=None,
                   help="URDF of the serial chain (default: the one stored in the checkpoint)")
    p.add_argument("--ee", default=None, help="end-effector link of --urdf")


def _ik(what: str, args: list[str]) -> int:
    from .baselines.jacobian_ik import REFINE_ITERATIONS
    from .solve import format_solutions, read_targets, refine, solve

    p = argparse.ArgumentParser(prog=f"cntrain ik {what}",
                                description="joint angles for target positions from a trained IK network")
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint of `cntrain reproduce ik` (checkpoints/*.pt)")
    p.add_argument("--targets", required=True, help="FILE.csv (x,y,z rows) or FILE.npy ([M, 3]), metres")
    p.add_argument("--out", default=None, help="write the solutions as CSV here instead of printing them")
    p.add_argument("--refine", action="store_true",
                   help="exact IK: the network's answer starts Jacobian steps; targets still outside "
                        "--tolerance fall back to multi-start Jacobian IK (CSV columns within_tolerance, "
                        "fell_back)")
    p.add_argument("--iterations", type=int, default=None,
                   help=f"with --refine: Jacobian iterations from the network's answer "
                        f"(default {REFINE_ITERATIONS})")
    p.add_argument("--tolerance", type=float, default=1e-3, help="with --refine: metres (default 1 mm)")
    p.add_argument("--no-fallback", action="store_true",
                   help="with --refine: no multi-start fallback (bounded time); misses are only flagged")
    _kinematics_args(p)
    ns = p.parse_args(args)
    if not ns.refine and (ns.iterations is not None or ns.no_fallback or ns.tolerance != 1e-3):
        raise ValueError("--iterations, --tolerance and --no-fallback need --refine")
    iterations = REFINE_ITERATIONS if ns.iterations is None else ns.iterations
    if iterations < 0 or not ns.tolerance > 0:
        raise ValueError(f"--iterations must be >= 0 and --tolerance > 0 (metres), got {iterations} and "
                         f"{ns.tolerance}")
    targets = read_targets(ns.targets)
    if ns.refine:
        res, chain = refine(ns.checkpoint, targets, iterations, ns.urdf, ns.ee, ns.tolerance,
                            fallback=not ns.no_fallback)
        q, err = res.q, res.error
        text = format_solutions(targets, q, err, chain, res)
    else:
        q, err, chain = solve(ns.checkpoint, targets, ns.urdf, ns.ee)
        text = format_solutions(targets, q, err, chain)
    if ns.out is None:
        print(text, end="")
    else:
        atomic_write_text(ns.out, text)
    written = f"; written to {ns.out}" if ns.out else ""
    if ns.refine:
        missed = int((~res.converged).sum())
        print(f"{len(err)} targets, {iterations} Jacobian iterations from the network: mean FK error "
              f"{1e3 * float(err.mean()):.4f} mm, max {1e3 * float(err.max()):.4f} mm, "
              f"{int(res.fell_back.sum())} fell back to multi-start Jacobian IK, {missed} not within "
              f"{1e3 * ns.tolerance:g} mm (out of reach or missed; within_tolerance=0){written}",
              file=sys.stderr)
        return 0
    far = int((err > 0.01).sum())
    print(f"{len(err)} targets: mean FK error {100 * float(err.mean()):.3f} cm, "
          f"max {100 * float(err.max()):.3f} cm, {far} beyond 1 cm (out of reach or missed)" + written,
          file=sys.stderr)
    return 0


def _bench(what: str, args: list[str]) -> int:
    if what == "critic":
        from .bench_critic import main as bench_critic

        return bench_critic(args)
    if what == "pendulum":
        return _bench_pendulum(args)
    if what == "es":
        return _bench_es(args)
    from .bench import bench_ik, bench_step

    p = argparse.ArgumentParser(prog=f"cntrain bench {what}")
    if what == "ik":
        p.add_argument("--checkpoint", required=True,
                       help="IK checkpoint (e.g. runs/ik/checkpoints/theta@200.pt)")
        p.add_argument("--n-targets", type=int, default=10_000)
        p.add_argument("--repeats", type=int, default=5)
        p.add_argument("--refine-iterations", default="1,2,5,10",
                       help="comma-separated K: rows of the network-seeded Jacobian refinement "
                            "(and the default K)")
        _kinematics_args(p)
        ik_ns = p.parse_args(args)
        if ik_ns.n_targets < 1 or ik_ns.repeats < 1:
            raise ValueError("--n-targets and --repeats must be >= 1")
        try:
            ks = [int(k) for k in ik_ns.refine_iterations.split(",")]
        except ValueError:
            raise ValueError(f"--refine-iterations must be comma-separated integers, got "
                             f"{ik_ns.refine_iterations!r}") from None
        if min(ks) < 0:
            raise ValueError("--refine-iterations must be >= 0")
        result = bench_ik(ik_ns.checkpoint, ik_ns.n_targets, ik_ns.repeats, urdf=ik_ns.urdf, ee=ik_ns.ee,
                          refine_iterations=ks)
        print(json.dumps(result, indent=2))
        return 0
    p.add_argument("--widths", default="200,1000", help="comma-separated hidden widths")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--repeats", type=int, default=7)
    ns = p.parse_args(args)
    try:
        widths = [int(w) for w in ns.widths.split(",")]
    except ValueError:
        raise ValueError(f"--widths must be comma-separated integers, got {ns.widths!r}") from None
    if ns.batch_size < 1 or ns.repeats < 1 or min(widths) < 1:
        raise ValueError("--batch-size, --repeats and --widths must be >= 1")
    print(json.dumps(bench_step(widths, ns.batch_size, ns.repeats), indent=2))
    return 0


def _bench_es(args: list[str]) -> int:
    from .bench_es import bench_es

    p = argparse.ArgumentParser(prog="cntrain bench es")
    p.add_argument("--task", default="ik", help="a task of `cntrain compare` (network, critic, ES settings)")
    p.add_argument("--algorithms", default="snes,cmaes,pgpe,cem", help="comma-separated ES peers")
    p.add_argument("--batch", type=int, default=None, help="inputs per fitness (default: the tuned one)")
    p.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    p.add_argument("--calls", type=int, default=10, help="generations per round")
    ns = p.parse_args(args)
    algorithms = [a for a in ns.algorithms.split(",") if a]
    print(json.dumps(bench_es(ns.task, algorithms, ns.batch, ns.repeats, ns.calls), indent=2))
    return 0


def _bench_pendulum(args: list[str]) -> int:
    from .bench_pendulum import bench_pendulum

    p = argparse.ArgumentParser(prog="cntrain bench pendulum")
    p.add_argument("--target", type=float, default=-150.0, help="100-episode mean return to reach")
    p.add_argument("--eval-seed", type=int, default=10_000, help="episodes start at reset(seed=BASE + e)")
    p.add_argument("--seconds", type=float, default=3.0, help="seconds per throughput measurement")
    p.add_argument("--seeds", type=int, nargs="+", default=[0],
                   help="training seeds for CNT and DDPG (several: the times are their lower median)")
    p.add_argument("--explore-sigma", type=float, default=0.0,
                   help="CNT's exploration noise in N m (beyond the paper; 0: off)")
    p.add_argument("--explore-samples", type=int, default=1,
                   help="with --explore-sigma: noise draws per network, the best scored stands for it")
    ns = p.parse_args(args)
    if ns.seconds <= 0:
        raise ValueError("--seconds must be > 0")
    print(json.dumps(bench_pendulum(ns.target, ns.eval_seed, ns.seconds, seeds=tuple(ns.seeds),
                                    explore_sigma=ns.explore_sigma, explore_samples=ns.explore_samples),
                     indent=2))
    return 0


def _eval(what: str, args: list[str]) -> int:
    from .tasks import pendulum as task

    p = argparse.ArgumentParser(
        prog=f"cntrain eval {what}",
        description="score a saved network (.pt) or SB3 model (.zip) in Pendulum-v1",
    )
    p.add_argument(
        "--checkpoint", type=Path, required=True, help="cntrain checkpoint (.pt) or SB3 model (.zip)"
    )
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--eval-seed", type=int, default=10_000, help="episodes start at reset(seed=BASE + e)")
    p.add_argument("--apply", type=int, default=5, help="torques applied per plan (cntrain networks; SB3: 1)")
    p.add_argument("--rollout", action="store_true",
                   help="beyond the paper: fly the controller inside the rollout algorithm (RolloutPlanner: "
                        "the true model scores noisy copies of its next torques to the episode's end)")
    p.add_argument("--rollout-candidates", type=int, default=256, help="with --rollout: sequences per query")
    p.add_argument("--rollout-sigma", type=float, default=1.5, help="with --rollout: noise std (N m)")
    p.add_argument("--rollout-apply", type=int, default=5, help="with --rollout: torques applied per query")
    p.add_argument("--trust", action="store_true",
                   help="allow an SB3 .zip: SB3 files are cloudpickle and run code when loaded, so pass it "
                        "only for a file you trust")
    ns = p.parse_args(args)
    if ns.episodes < 1:
        raise ValueError("--episodes must be >= 1")
    if ns.eval_seed < 0:
        raise ValueError(f"--eval-seed must be >= 0 (episodes start at reset(seed=BASE + e)), "
                         f"got {ns.eval_seed}")
    if ns.apply < 1:
        raise ValueError(f"--apply must be >= 1, got {ns.apply}")
    planner: task.Planner
    if ns.checkpoint.suffix == ".zip":
        if not ns.trust:
            raise ValueError(f"{str(ns.checkpoint)!r} is an SB3 model: SB3 files are cloudpickle and run "
                             "code when loaded, so cntrain loads one only with --trust (a file you trust)")
        from .baselines.sb3 import load_sb3, sb3_planner

        planner, apply = sb3_planner(load_sb3(ns.checkpoint, trust=True)), 1
    else:
        from .core.checkpoint import check_network_io, load

        net, apply = load(ns.checkpoint, kind="pendulum"), ns.apply
        horizon = check_network_io(net, ns.checkpoint, 3, None, "the pendulum state cos, sin, omega",
                                   "the next torques")
        if not 1 <= apply <= horizon or 200 % apply:
            raise ValueError(
                f"--apply {apply} must be in [1, {horizon}] (the network's horizon) and divide 200"
            )
        planner = task.network_planner(net)
    extra: dict[str, object] = {}
    if ns.rollout:
        from .baselines.pendulum_control import RolloutPlanner

        planner = RolloutPlanner(planner, apply, ns.rollout_candidates, ns.rollout_sigma, ns.rollout_apply)
        extra = {"rollout": {"candidates": ns.rollout_candidates, "sigma": ns.rollout_sigma,
                             "base_apply": apply}}
        apply = ns.rollout_apply
    returns = task.run_episodes(planner, range(ns.eval_seed, ns.eval_seed + ns.episodes), apply=apply)[0]
    print(
        json.dumps(
            {
                "checkpoint": str(ns.checkpoint),
                "apply": apply,
                **extra,
                "eval_seed": ns.eval_seed,
                **task.summarize(returns),
            },
            indent=2,
        )
    )
    return 0


def _convert(args: list[str]) -> int:
    from .core.checkpoint import convert

    p = argparse.ArgumentParser(
        prog="cntrain convert",
        description="rewrite an old-format checkpoint (a pickle) as a data-only checkpoint; reading the "
                    "old file unpickles it, which runs any code inside it, so this needs --trust",
    )
    p.add_argument("old", type=Path, help="the old checkpoint (.pt)")
    p.add_argument("new", type=Path, help="where to write the converted checkpoint")
    p.add_argument("--trust", action="store_true", help="you trust the old file (it runs when unpickled)")
    ns = p.parse_args(args)
    if ns.old.resolve() == ns.new.resolve():
        raise ValueError("cntrain convert: NEW must differ from OLD (keep the old file until the new one "
                         "loads)")
    held = convert(ns.old, ns.new, trust=ns.trust)
    print(f"cntrain: wrote {ns.new} (a {held} checkpoint, format 2)", file=sys.stderr)
    return 0


def _missing_module(exc: ModuleNotFoundError, command: str) -> str | None:
    """The one-line message for an optional dependency that is not installed (None: not one)."""
    name = exc.name or ""
    if not name or name.split(".")[0] == "cntrain":
        return None  # a bug of ours, not a missing extra
    package, extra = extra_for(name)
    return f"{command} needs {package}: pip install 'cntrain[{extra}]'"


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (an OSError without one: its class and errno text)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cntrain", description="Collaborative Network Training (Bretan et al., AAMAS 2019)",
        epilog="the paper's experiments need the paper extra: pip install 'cntrain[paper]'",
    )
    parser.add_argument("--version", action="version", version=f"cntrain {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    rep = sub.add_parser("reproduce", help=f"reproduce a table of the paper: {', '.join(EXPERIMENTS)}",
                         add_help=False)
    rep.add_argument("experiment", nargs="?", choices=sorted(EXPERIMENTS))
    bench = sub.add_parser("bench", help="performance benchmarks: step | ik | pendulum | critic | es",
                           add_help=False)
    bench.add_argument("what", choices=["step", "ik", "pendulum", "critic", "es"])
    ev = sub.add_parser("eval", help="score a saved policy: pendulum", add_help=False)
    ev.add_argument("what", choices=["pendulum"])
    ik_cmd = sub.add_parser("ik", help="use a trained IK network: solve", add_help=False)
    ik_cmd.add_argument("what", choices=["solve"])
    sub.add_parser("convert", help="rewrite an old-format checkpoint you trust: convert OLD NEW --trust",
                   add_help=False)
    sub.add_parser("compare", help="CNT against evolution strategies, REINFORCE and the gradient oracle on "
                   "one task, same network, critic and budget: compare TASK --help", add_help=False)
    sub.add_parser("compare-merge", help="join result folders of `cntrain compare` (seeds or methods run "
                   "apart) into one table: compare-merge DIR [DIR ...] --out OUT", add_help=False)
    sub.add_parser("sweep", help="a grid of --set values x seeds, each a Ray Tune trial: sweep EXPERIMENT "
                   "--help", add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ns, rest = _parser().parse_known_args(argv[:2])
    rest += argv[2:]
    try:
        if ns.command == "reproduce":
            if ns.experiment is None:  # `cntrain reproduce --help`, or no experiment named
                asked = bool({"-h", "--help"} & set(rest))
                print(_reproduce_help(), file=sys.stdout if asked else sys.stderr)
                return 0 if asked else 2
            return _reproduce(ns.experiment, rest)
        if ns.command == "eval":
            return _eval(ns.what, rest)
        if ns.command == "ik":
            return _ik(ns.what, rest)
        if ns.command == "convert":
            return _convert(rest)
        if ns.command == "compare":
            from .compare import main as compare

            return compare(rest)
        if ns.command == "compare-merge":
            from .compare_merge import main as compare_merge

            return compare_merge(rest)
        if ns.command == "sweep":
            from .sweep import main as sweep

            return sweep(rest)
        return _bench(ns.what, rest)
    except (ValueError, OSError, MissingExtraError) as exc:  # CheckpointError is a ValueError
        print(f"cntrain: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        message = _missing_module(exc, " ".join(["cntrain", *argv[:2]]))
        if message is None:
            raise
        print(f"cntrain: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cntrain: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
