"""``cntrain compare-merge``: join ``cntrain compare`` result folders into one table.

    cntrain compare ik --methods cmaes --seed 0 --seeds 1 --out runs/cmaes-0    # one core
    cntrain compare ik --methods cmaes --seed 1 --seeds 1 --out runs/cmaes-1    # another
    cntrain compare-merge runs/compare-ik runs/cmaes-0 runs/cmaes-1 --out runs/compare-ik-all

Seeds or methods run apart (other cores, other machines of one kind) become the table one
command would have written: a method's seeds are joined into one row, ordered by seed, with its
figures recomputed from the per-seed ones; a row that only one folder holds is kept as it is;
``best_peer`` and CNT's evaluations to reach it are computed again (docs/compare.md, "Output").
Folders of another task, budget, metric or machine are refused, as are seeds given twice and
one method's rows with different settings (``--rename`` keeps both as rows of their own).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import statistics
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["main", "merge"]

SAME = ("task", "budget_evals", "metric", "higher_is_better", "machine")
"""What every merged folder must share (rows of other machines are not comparable: docs/compare.md (d))."""


def _seeds(res: Mapping[str, Any], row: Mapping[str, Any]) -> list[int] | None:
    """A row's training seeds: its ``seeds``, else those of the folder's one ``cntrain compare``
    command; None where neither says (a folder merged by hand)."""
    if "seeds" in row:
        return [int(s) for s in row["seeds"]]
    command = str(res.get("command", ""))
    if not command.startswith("cntrain compare ") or " ; " in command:
        return None
    from .compare import _parser

    try:
        ns = _parser().parse_args(shlex.split(command)[2:])
    except SystemExit:
        return None
    seeds = list(range(ns.seed, ns.seed + ns.seeds))
    return seeds if len(seeds) == len(row.get("per_seed", ())) else None


def _nan(x: Any) -> Any:
    """JSON's null (what a non-finite number is written as) back to NaN, in numbers and lists of them."""
    if x is None:
        return math.nan
    return [_nan(v) for v in x] if isinstance(x, list) else x


def _numbers(row: Mapping[str, Any]) -> dict[str, Any]:
    """A row as read from results.json with its nulls read back as NaN (an SB3 row's ``best_val``)."""
    out = dict(row)
    for key in ("per_seed", "curve", "curve_wall", "band", "seed_curves", "best_val"):
        if key in out:
            out[key] = _nan(out[key])
    if "final" in out:
        out["final"] = {k: _nan(v) for k, v in out["final"].items()}
    return out


def _join(name: str, parts: Sequence[tuple[str, dict[str, Any], list[int]]]) -> dict[str, Any]:
    """One method's rows (errors, lower is better) from several folders -> one row over their seeds."""
    from .compare_report import _mean_curve

    where = ", ".join(d for d, _, _ in parts)
    first = parts[0][1]
    for d, row, _ in parts[1:]:
        if row.get("settings") != first.get("settings"):
            raise ValueError(f"row {name!r} has other settings in {d} than in {parts[0][0]}; "
                             f"keep both with --rename {d}:{name}=NEW_NAME")
    for d, row, _ in parts:
        if "seed_curves" not in row or "seed_wall_s" not in row:
            raise ValueError(f"row {name!r} of {d} has no per-seed curves (written before cntrain kept "
                             "them), so it cannot be joined with other seeds; merge it alone")
    seeds = [s for _, _, ss in parts for s in ss]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"row {name!r}: seeds {sorted(seeds)} of {where} repeat a seed; "
                         "drop one of the folders")
    per = sorted((s, row["per_seed"][i], row["seed_wall_s"][i], row["seed_curves"][i])
                 for _, row, ss in parts for i, s in enumerate(ss))
    finals = [p[1] for p in per]
    curves = [p[3] for p in per]
    curve = _mean_curve(curves) if all(curves) else []
    weights = [len(ss) for _, _, ss in parts]
    info_keys = set.intersection(*(set(row.get("info", {})) for _, row, _ in parts))
    return {
        "final": {"mean": statistics.fmean(finals),
                  "std": statistics.stdev(finals) if len(finals) > 1 else 0.0},
        "per_seed": finals,
        "evals": int(statistics.fmean([r["evals"] for _, r, _ in parts], weights=weights)),
        "wall_s": statistics.fmean(p[2] for p in per),
        "curve": [[c[0], c[2]] for c in curve],
        "curve_wall": [[c[1], c[2]] for c in curve],
        "band": [[c[0], c[3], c[4]] for c in curve],
        "best_val": statistics.fmean(min(p[2] for p in c) for c in curves) if curve else math.nan,
        "seed_wall_s": [p[2] for p in per],
        "seed_curves": curves,
        "settings": first.get("settings"),
        "info": {k: statistics.fmean([r["info"][k] for _, r, _ in parts], weights=weights)
                 for k in sorted(info_keys)},
        "seeds": [p[0] for p in per],
    }


def merge(folders: Sequence[tuple[str, Mapping[str, Any]]], renames: Mapping[tuple[str, str], str],
          command: str) -> dict[str, Any]:
    """The results.json object of ``folders`` (``(name, results.json object)``) merged; ``renames``
    maps ``(folder, row)`` to the row's name in the merge.  ``ValueError`` naming the folder and
    the field where they cannot be merged."""
    from .compare_methods import PEERS
    from .compare_report import _as_score, results

    if not folders:
        raise ValueError("name at least one result folder of `cntrain compare`")
    base_name, base = folders[0]
    for d, res in folders:
        missing = [k for k in (*SAME, "rows") if k not in res]
        if missing:
            raise ValueError(f"{d}/results.json is not a `cntrain compare` result (no {', '.join(missing)})")
        for key in SAME:
            if res[key] != base[key]:
                raise ValueError(f"{d} has another {key} than {base_name} ({res[key]!r} against "
                                 f"{base[key]!r}); merge only runs of one task, budget and machine")
    for (d, row), new in renames.items():
        held = dict(folders).get(d)
        if held is None or row not in held["rows"]:
            why = "no such folder among the inputs" if held is None else f"{d} has no row {row!r}"
            raise ValueError(f"--rename {d}:{row}={new}: {why}")
    hib = bool(base["higher_is_better"])
    groups: dict[str, list[tuple[str, dict[str, Any], list[int] | None]]] = {}
    for d, res in folders:
        for name, read in res["rows"].items():
            row = _numbers(read)
            as_error = _as_score(row) if hib else row  # a score row back to errors (its own inverse)
            groups.setdefault(renames.get((d, name), name), []).append((d, as_error, _seeds(res, row)))
    rows: dict[str, Any] = {}
    for name, parts in groups.items():
        if len(parts) == 1:
            kept, seeds = parts[0][1], parts[0][2]
            rows[name] = kept if seeds is None else {**kept, "seeds": seeds}
            continue
        unknown = [d for d, _, s in parts if s is None]
        if unknown:
            raise ValueError(f"row {name!r} of {unknown[0]} does not say its seeds (a folder merged by "
                             f"hand), so it cannot be joined with the other folders' {name!r}; "
                             "--rename one of them")
        rows[name] = _join(name, [(d, r, s) for d, r, s in parts if s is not None])
    budgets = {str(res.get("budget", "custom")) for _, res in folders}
    notes = [n for _, res in folders for n in res.get("notes", [])]
    return results(base["task"], budgets.pop() if len(budgets) == 1 else "custom", base["budget_evals"],
                   base["metric"], rows, PEERS, higher_is_better=hib,
                   seeds=max(len(r["per_seed"]) for r in rows.values()),
                   tuning={d: res.get("tuning") for d, res in folders}, machine=base["machine"],
                   command=command, jobs=max(int(res.get("jobs", 1)) for _, res in folders),
                   merged_from=[{"folder": d, "command": res.get("command"), "jobs": res.get("jobs", 1)}
                                for d, res in folders], **({"notes": notes} if notes else {}))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"cntrain: error: {message}\n")
        raise SystemExit(2)


def main(argv: list[str]) -> int:
    """``cntrain compare-merge DIR [DIR ...] --out OUT``; returns the exit code."""
    from .compare_report import _as_score, plot, table
    from .core.checkpoint import atomic_write_text
    from .experiments.common import prepare_out, write_json

    p = _Parser(prog="cntrain compare-merge", description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("folders", nargs="+", type=Path, help="result folders of `cntrain compare` (results.json)")
    p.add_argument("--out", type=Path, required=True, help="a new folder for the merged results")
    p.add_argument("--rename", action="append", default=[], metavar="DIR:ROW=NAME",
                   help="give the row ROW of folder DIR another name in the merge (repeatable)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing output folder written by cntrain")
    args = p.parse_args(argv)
    names = [str(f) for f in args.folders]
    if len(set(names)) != len(names):
        p.error(f"a folder is named twice: {' '.join(names)}")
    if any(args.out.resolve() == f.resolve() for f in args.folders):
        p.error(f"--out {args.out} is one of the input folders; write the merge to a new folder")
    renames: dict[tuple[str, str], str] = {}
    for item in args.rename:
        left, eq, new = item.partition("=")
        folder, colon, row = left.rpartition(":")
        if not (eq and colon and folder and row and new):
            p.error(f"--rename {item!r} is not DIR:ROW=NAME")
        renames[(str(Path(folder)), row)] = new
    folders = []
    for f in args.folders:
        path = f / "results.json"
        try:
            folders.append((str(f), json.loads(path.read_text())))
        except FileNotFoundError:
            p.error(f"{path} does not exist; name folders written by `cntrain compare`")
        except json.JSONDecodeError as exc:
            p.error(f"{path} is not JSON ({exc.msg}, line {exc.lineno})")
    command = "cntrain compare-merge " + " ".join(argv)
    try:
        res = merge(folders, renames, command)
        prepare_out(args.out, args.overwrite, False)
    except ValueError as exc:  # nothing written: one line
        sys.stderr.write(f"cntrain: error: {exc}\n")
        return 2
    write_json(args.out / "results.json", res)
    atomic_write_text(args.out / "table.md", table(res, command))
    shown = res["rows"]
    rows = {k: _as_score(v) for k, v in shown.items()} if res["higher_is_better"] else shown  # errors again
    title = f"{res['task']}: {res['budget_evals']:,} critic evaluations, merged"
    ylabel = f"validation {'minus ' if res['higher_is_better'] else ''}{res['metric']}"
    plot(args.out / "curves_evals.png", rows, "evals", title, ylabel)
    plot(args.out / "curves_wall.png", rows, "wall", title, ylabel)
    print(f"wrote {args.out}: {', '.join(shown)}; best peer {res['best_peer']}", flush=True)
    return 0
