"""Command line: ``cntrain reproduce <experiment>``, ``cntrain eval pendulum``, ``cntrain bench <what>``.

Experiment flags are generated from the experiment's config dataclass (tyro);
``--budget`` (and, for pendulum and drum, ``--recipe``) picks the preset the other flags
start from.  Bad arguments exit with status 2 and a one-line message; Ctrl-C saves a checkpoint and exits 130.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
import tyro

from .core.checkpoint import atomic_write_text
from .experiments import drum, fk, griewank, ik, pendulum

# name -> (config class, preset builder, runner)
EXPERIMENTS: dict[str, tuple[type, Callable[..., Any], Callable[[Any], dict[str, Any]]]] = {
    "griewank": (griewank.GriewankConfig, griewank.config_for, griewank.run),
    "pendulum": (pendulum.PendulumConfig, pendulum.config_for, pendulum.run),
    "fk": (fk.FKConfig, fk.config_for, fk.run),
    "ik": (ik.IKConfig, ik.config_for, ik.run),
    "drum": (drum.DrumExperimentConfig, drum.config_for, drum.run),
}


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


def _parse(cls: type, args: list[str], default: Any, prog: str) -> Any:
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


def _reproduce(name: str, args: list[str]) -> int:
    cls, preset, runner = EXPERIMENTS[name]
    base = cls()
    # presets the other flags start from: the budget, then (pendulum, drum) a named recipe
    recipe = {"recipe": _flag(args, "--recipe", base.recipe)} if hasattr(base, "recipe") else {}
    default = preset(_flag(args, "--budget", base.budget), **recipe)
    cfg = _parse(cls, args, default, f"cntrain reproduce {name}")
    results = runner(cfg)
    out = Path(cfg.out)
    print((out / "table.md").read_text())
    print(f"results: {out / 'results.json'}  plots: {out}/*.png  wall: {results['wall_s']:.1f} s")
    return 0


def _kinematics_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--urdf", default=None,
                   help="URDF of the serial chain (default: the one stored in the checkpoint)")
    p.add_argument("--ee", default=None, help="end-effector link of --urdf")


def _ik(what: str, args: list[str]) -> int:
    from .solve import format_solutions, read_targets, solve

    p = argparse.ArgumentParser(prog=f"cntrain ik {what}",
                                description="joint angles for target positions from a trained IK network")
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint of `cntrain reproduce ik` (checkpoints/*.pt)")
    p.add_argument("--targets", required=True, help="FILE.csv (x,y,z rows) or FILE.npy ([M, 3]), metres")
    p.add_argument("--out", default=None, help="write the solutions as CSV here instead of printing them")
    _kinematics_args(p)
    ns = p.parse_args(args)
    targets = read_targets(ns.targets)
    q, err, chain = solve(ns.checkpoint, targets, ns.urdf, ns.ee)
    text = format_solutions(targets, q, err, chain)
    if ns.out is None:
        print(text, end="")
    else:
        atomic_write_text(ns.out, text)
    far = int((err > 0.01).sum())
    print(f"{len(err)} targets: mean FK error {100 * float(err.mean()):.3f} cm, "
          f"max {100 * float(err.max()):.3f} cm, {far} beyond 1 cm (out of reach or missed)"
          + (f"; written to {ns.out}" if ns.out else ""),
          file=sys.stderr)
    return 0


def _bench(what: str, args: list[str]) -> int:
    if what == "pendulum":
        return _bench_pendulum(args)
    from .bench import bench_ik, bench_step

    p = argparse.ArgumentParser(prog=f"cntrain bench {what}")
    if what == "ik":
        p.add_argument("--checkpoint", required=True,
                       help="IK checkpoint (e.g. runs/ik/checkpoints/theta@200.pt)")
        p.add_argument("--n-targets", type=int, default=10_000)
        p.add_argument("--repeats", type=int, default=5)
        _kinematics_args(p)
        ik_ns = p.parse_args(args)
        if ik_ns.n_targets < 1 or ik_ns.repeats < 1:
            raise ValueError("--n-targets and --repeats must be >= 1")
        result = bench_ik(ik_ns.checkpoint, ik_ns.n_targets, ik_ns.repeats, urdf=ik_ns.urdf, ee=ik_ns.ee)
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
    ns = p.parse_args(args)
    if ns.episodes < 1:
        raise ValueError("--episodes must be >= 1")
    planner: task.Planner
    if ns.checkpoint.suffix == ".zip":
        from .baselines.sb3 import load_sb3, sb3_planner

        planner, apply = sb3_planner(load_sb3(ns.checkpoint)), 1
    else:
        from .core.checkpoint import load

        net, apply = load(ns.checkpoint), ns.apply
        with torch.no_grad():
            horizon = net(torch.zeros(1, 3)).shape[-1]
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


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="cntrain", description="Collaborative Network Training")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="reproduce a table of the paper", add_help=False)
    rep.add_argument("experiment", choices=sorted(EXPERIMENTS))
    bench = sub.add_parser("bench", help="performance benchmarks", add_help=False)
    bench.add_argument("what", choices=["step", "ik", "pendulum"])
    ev = sub.add_parser("eval", help="score a saved policy", add_help=False)
    ev.add_argument("what", choices=["pendulum"])
    ik_cmd = sub.add_parser("ik", help="use a trained IK network", add_help=False)
    ik_cmd.add_argument("what", choices=["solve"])
    ns, rest = parser.parse_known_args(argv[:2])
    rest += argv[2:]
    try:
        if ns.command == "reproduce":
            return _reproduce(ns.experiment, rest)
        if ns.command == "eval":
            return _eval(ns.what, rest)
        if ns.command == "ik":
            return _ik(ns.what, rest)
        return _bench(ns.what, rest)
    except (ValueError, FileNotFoundError) as exc:
        print(f"cntrain: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(
            f"cntrain: interrupted ({exc or 'no checkpoint yet'}); rerun with --resume to continue",
            file=sys.stderr,
        )
        hint = "" if "--overwrite" in str(exc) else "; rerun with --resume to continue"
        print(f"cntrain: interrupted ({exc or 'no checkpoint yet'}){hint}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
