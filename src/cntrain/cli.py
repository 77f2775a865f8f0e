"""Command line: ``cntrain reproduce <experiment> ...`` and ``cntrain bench <what> ...``.

Experiment flags are generated from the experiment's config dataclass (tyro);
``--budget`` picks the preset the other flags start from.  Bad arguments exit
with status 2 and a one-line message; Ctrl-C saves a checkpoint and exits 130.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import tyro

from .experiments import drum, griewank

# name -> (config class, preset builder, runner)
EXPERIMENTS: dict[str, tuple[type, Callable[..., Any], Callable[[Any], dict[str, Any]]]] = {
    "griewank": (griewank.GriewankConfig, griewank.config_for, griewank.run),
    "drum": (drum.DrumExperimentConfig, drum.config_for, drum.run),
}


def _budget(args: Sequence[str], default: str) -> str:
    for i, a in enumerate(args):
        if a == "--budget" and i + 1 < len(args):
            return args[i + 1]
        if a.startswith("--budget="):
            return a.split("=", 1)[1]
    return default


def _parse(cls: type, args: list[str], default: Any, prog: str) -> Any:
    """tyro parsing, with its boxed error messages turned into one line (exit 2)."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=args, default=default, prog=prog,
                            description=(cls.__doc__ or "").split("\n")[0])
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
    budget = _budget(args, cls().budget)
    cfg = _parse(cls, args, preset(budget), f"cntrain reproduce {name}")
    results = runner(cfg)
    out = Path(cfg.out)
    print((out / "table.md").read_text())
    print(f"results: {out / 'results.json'}  plots: {out}/*.png  wall: {results['wall_s']:.1f} s")
    return 0


def _bench(what: str, args: list[str]) -> int:
    from .bench import bench_step

    p = argparse.ArgumentParser(prog=f"cntrain bench {what}")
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


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="cntrain", description="Collaborative Network Training")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="reproduce a table of the paper", add_help=False)
    rep.add_argument("experiment", choices=sorted(EXPERIMENTS))
    bench = sub.add_parser("bench", help="performance benchmarks", add_help=False)
    bench.add_argument("what", choices=["step"])
    ns, rest = parser.parse_known_args(argv[:2])
    rest += argv[2:]
    try:
        if ns.command == "reproduce":
            return _reproduce(ns.experiment, rest)
        return _bench(ns.what, rest)
    except (ValueError, FileNotFoundError) as exc:
        print(f"cntrain: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"cntrain: interrupted ({exc or 'no checkpoint yet'}); rerun with --resume to continue",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
