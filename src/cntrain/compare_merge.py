"""``cntrain compare-merge``: join ``cntrain compare`` result folders into one table.

    cntrain compare ik --methods cmaes --seed 0 --seeds 1 --out runs/cmaes-0    # one core
    cntrain compare ik --methods cmaes --seed 1 --seeds 1 --out runs/cmaes-1    # another
    cntrain compare-merge runs/compare-ik runs/cmaes-0 runs/cmaes-1 --out runs/compare-ik-all

Seeds or methods run apart (other cores, other machines of one kind) become the table one
command would have written: a method's seeds are joined into one row, ordered by seed, with its
figures recomputed from the per-seed ones (:func:`~cntrain.compare_report.seed_row`, as one run
builds them); a row that only one folder holds is kept as it is; rows come in the order the
folders first show them; ``best_peer`` and CNT's evaluations to reach it are computed again
(docs/compare.md, "Output").  Refused: folders of another task, budget, metric, machine or
validation (``--points``, ``--n-val``), a seed given twice, and one method's rows with other
settings or other measurement points (``--rename`` keeps both as rows of their own).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import shlex
import statistics
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["main", "merge"]

SAME = ("task", "budget_evals", "metric", "higher_is_better", "machine")
"""What every merged folder must share (rows of other machines are not comparable: docs/compare.md (d))."""

VALIDATION = ("points", "n_val")
"""Validation flags of ``cntrain compare`` that must agree where a folder records or its command says them."""

Part = tuple[str, str, dict[str, Any], list[int] | None]
"""``(folder, the row's name there, the row in errors, its seeds or None)``."""


def _command_args(res: Mapping[str, Any]) -> argparse.Namespace | None:
    """The arguments of the folder's one ``cntrain compare`` command; None where it has none (a folder
    merged by hand or by ``compare-merge``) or it does not parse (an older version's flags)."""
    command = res.get("command")
    if not isinstance(command, str) or not command.startswith("cntrain compare ") or " ; " in command:
        return None
    from .compare import _parser

    try:
        with contextlib.redirect_stderr(io.StringIO()):  # argparse's own message is not ours to print
            return _parser().parse_args(shlex.split(command)[2:])
    except (SystemExit, ValueError):
        return None


def _seeds(ns: argparse.Namespace | None, row: Mapping[str, Any]) -> list[int] | None:
    """A row's training seeds: its ``seeds``, else those of its folder's command ``ns``; None where
    neither says."""
    if "seeds" in row:
        return list(row["seeds"])
    if ns is None:
        return None
    seeds = list(range(ns.seed, ns.seed + ns.seeds))
    return seeds if len(seeds) == len(row["per_seed"]) else None


def _validation(res: Mapping[str, Any], ns: argparse.Namespace | None) -> dict[str, Any]:
    """The folder's ``--points`` and ``--n-val`` where it records them or its command ``ns`` says them."""
    return {k: res[k] if k in res else getattr(ns, k) for k in VALIDATION if k in res or ns is not None}


def _check(folder: str, res: Any) -> None:
    """``ValueError`` naming what is missing or malformed in a folder's results.json."""
    what = f"{folder}/results.json"
    if not isinstance(res, dict):
        raise ValueError(f"{what} is not a `cntrain compare` result (not a JSON object)")
    missing = [k for k in (*SAME, "rows") if k not in res]
    if missing:
        raise ValueError(f"{what} is not a `cntrain compare` result (no {', '.join(missing)})")
    if not isinstance(res["rows"], dict) or not res["rows"]:
        raise ValueError(f"{what}: rows must be a non-empty object of method rows")
    if not isinstance(res.get("jobs", 1), int):
        raise ValueError(f"{what}: jobs must be an integer")
    for name, row in res["rows"].items():
        ok = (isinstance(row, dict) and isinstance(row.get("final"), dict)
              and {"mean", "std"} <= set(row["final"]) and isinstance(row.get("per_seed"), list)
              and isinstance(row.get("evals"), int) and isinstance(row.get("curve"), list)
              and isinstance(row.get("best_val", 0.0), (int, float, type(None)))
              and isinstance(row.get("info", {}), dict)
              and all(isinstance(v, (int, float)) for v in row.get("info", {}).values()))
        if not ok:
            raise ValueError(f"{what}: row {name!r} is not a row of `cntrain compare` (final, per_seed, "
                             "evals, curve, numbers in info)")
        seeds = row.get("seeds")
        if seeds is not None and not (isinstance(seeds, list) and all(isinstance(s, int) for s in seeds)
                                      and len(seeds) == len(row["per_seed"])):
            raise ValueError(f"{what}: row {name!r} has seeds {seeds!r}, not one integer per seed of "
                             "per_seed")
        for key in ("seed_curves", "seed_wall_s"):
            if key in row and row[key] and len(row[key]) != len(row["per_seed"]):
                raise ValueError(f"{what}: row {name!r} has {len(row[key])} {key} for "
                                 f"{len(row['per_seed'])} seeds")


def _nan(x: Any) -> Any:
    """JSON's null (what a non-finite number is written as) back to NaN, in numbers and lists of them."""
    if x is None:
        return math.nan
    return [_nan(v) for v in x] if isinstance(x, list) else x


def _numbers(row: Mapping[str, Any]) -> dict[str, Any]:
    """A row as read from results.json with its nulls read back as NaN (an SB3 row's ``best_val``)."""
    out = dict(row)
    for key in ("per_seed", "curve", "curve_wall", "band", "seed_curves", "seed_wall_s", "best_val"):
        if key in out:
            out[key] = _nan(out[key])
    out["final"] = {k: _nan(v) for k, v in out["final"].items()}
    return out


def _join(name: str, parts: Sequence[Part]) -> dict[str, Any]:
    """One method's rows (errors, lower is better) from several folders -> one row over their seeds."""
    from .compare_report import seed_row

    folder0, row0 = parts[0][0], parts[0][2]
    for folder, was, row, _ in parts:
        if row.get("settings") != row0.get("settings"):
            raise ValueError(f"row {name!r} has other settings in {folder} than in {folder0}; "
                             f"keep both with --rename {folder}:{was}=NEW_NAME")
        if not (row.get("seed_curves") and row.get("seed_wall_s")):
            raise ValueError(f"row {name!r} of {folder} has no per-seed curves (written before cntrain kept "
                             "them), so it cannot be joined with other seeds; merge it alone")
    seeds = [s for *_, ss in parts for s in ss or []]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"row {name!r}: seeds {sorted(seeds)} of {', '.join(p[0] for p in parts)} repeat a "
                         "seed; drop one of the folders")
    per = sorted((s, row["per_seed"][i], row["seed_wall_s"][i], row["seed_curves"][i], row["evals"])
                 for _, _, row, ss in parts for i, s in enumerate(ss or []))
    points = {tuple(p[0] for p in c) for c in (q[3] for q in per) if c}
    if len(points) > 1:
        raise ValueError(f"row {name!r}: the seeds of {', '.join(p[0] for p in parts)} were measured at "
                         "other evaluation counts (another --points or budget); merge them apart")
    weights = [len(ss or []) for *_, ss in parts]
    info = {k: statistics.fmean([row["info"][k] for _, _, row, _ in parts], weights=weights)
            for k in row0.get("info", {}) if all(k in row.get("info", {}) for _, _, row, _ in parts)}
    out = seed_row([p[1] for p in per], [p[4] for p in per], [p[2] for p in per],
                   [[tuple(x) for x in p[3]] for p in per], row0.get("settings"), info)
    return {**out, "seeds": [p[0] for p in per]}


def merge(folders: Sequence[tuple[str, Any]], renames: Mapping[tuple[str, str], str],
          command: str, notes: Sequence[str] = ()) -> dict[str, Any]:
    """The results.json object of ``folders`` (``(name, results.json object)``) merged; ``renames``
    maps ``(folder, row)`` to the row's name in the merge; ``notes`` are added to the folders'
    ``notes``.  ``ValueError`` naming the folder and the field where they cannot be merged."""
    from .compare_methods import PEERS
    from .compare_report import as_score, results

    if not folders:
        raise ValueError("name at least one result folder of `cntrain compare`")
    for folder, res in folders:
        _check(folder, res)
    base_name, base = folders[0]
    commands = {folder: _command_args(res) for folder, res in folders}
    checks = {folder: _validation(res, commands[folder]) for folder, res in folders}
    for folder, res in folders:
        for key in SAME:
            if res[key] != base[key]:
                raise ValueError(f"{folder} has another {key} than {base_name} ({res[key]!r} against "
                                 f"{base[key]!r}); merge only runs of one task, budget and machine")
        for key, value in checks[folder].items():
            other = next(((f, c[key]) for f, c in checks.items() if key in c and c[key] != value), None)
            if other is not None:
                raise ValueError(f"{folder} was validated with --{key.replace('_', '-')} {value}, {other[0]} "
                                 f"with {other[1]}; merge only runs validated alike")
    held = dict(folders)
    for (folder, was), new in renames.items():
        if folder not in held or was not in held[folder]["rows"]:
            why = "no such folder among the inputs" if folder not in held else f"{folder} has no row {was!r}"
            raise ValueError(f"--rename {folder}:{was}={new}: {why}")
    hib = bool(base["higher_is_better"])
    groups: dict[str, list[Part]] = {}
    for folder, res in folders:
        for name, read in res["rows"].items():
            row = _numbers(read)
            as_error = as_score(row) if hib else row  # a score row back to errors (its own inverse)
            for key in ("seed_curves", "seed_wall_s"):  # as_score adds an empty seed_curves to old rows
                if key not in read:
                    as_error.pop(key, None)
            groups.setdefault(renames.get((folder, name), name), []).append(
                (folder, name, as_error, _seeds(commands[folder], read)))
    rows: dict[str, Any] = {}
    for name, parts in groups.items():
        if len(parts) == 1:
            kept, seeds = parts[0][2], parts[0][3]
            rows[name] = kept if seeds is None else {**kept, "seeds": seeds}
            continue
        unknown = [p for p in parts if p[3] is None]
        if unknown:
            raise ValueError(f"row {name!r} of {unknown[0][0]} does not say its seeds (a folder merged by "
                             f"hand), so it cannot be joined with the other folders' {name!r}; "
                             f"--rename {unknown[0][0]}:{unknown[0][1]}=NEW_NAME")
        rows[name] = _join(name, parts)
    budgets = {str(res.get("budget", "custom")) for _, res in folders}
    notes = [*(n for _, res in folders for n in res.get("notes", []) if isinstance(n, str)), *notes]
    validation = {k: v for c in checks.values() for k, v in c.items()}
    return results(base["task"], budgets.pop() if len(budgets) == 1 else "custom", base["budget_evals"],
                   base["metric"], rows, PEERS, higher_is_better=hib,
                   seeds=max(len(r["per_seed"]) for r in rows.values()),
                   tuning={folder: res.get("tuning") for folder, res in folders}, machine=base["machine"],
                   command=command, jobs=max(int(res.get("jobs", 1)) for _, res in folders), **validation,
                   merged_from=[{"folder": folder, "command": res.get("command"), "jobs": res.get("jobs", 1)}
                                for folder, res in folders], **({"notes": notes} if notes else {}))


def main(argv: list[str]) -> int:
    """``cntrain compare-merge DIR [DIR ...] --out OUT``; returns the exit code."""
    from .compare import _Parser
    from .compare_report import write_folder
    from .experiments.common import prepare_out

    p = _Parser(prog="cntrain compare-merge", description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("folders", nargs="+", type=Path, help="result folders of `cntrain compare` (results.json)")
    p.add_argument("--out", type=Path, required=True, help="a new folder for the merged results")
    p.add_argument("--rename", action="append", default=[], metavar="DIR:ROW=NAME",
                   help="give the row ROW of folder DIR another name in the merge (repeatable)")
    p.add_argument("--note", action="append", default=[], metavar="TEXT",
                   help="a line for the merge's notes, e.g. how the folders were run (repeatable)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing output folder written by cntrain")
    args = p.parse_args(argv)
    where = {f.resolve(): str(f) for f in reversed(args.folders)}  # one name per folder: the first spelling
    if len(where) != len(args.folders):
        p.error(f"a folder is named twice: {' '.join(map(str, args.folders))}")
    out = args.out.resolve()
    inside = [name for path, name in where.items() if path == out or path.is_relative_to(out)]
    if inside:
        p.error(f"--out {args.out} holds the input folder {inside[0]}; write the merge to a new folder")
    renames: dict[tuple[str, str], str] = {}
    for item in args.rename:
        left, eq, new = item.partition("=")
        folder, colon, row = left.rpartition(":")
        if not (eq and colon and folder and row and new):
            p.error(f"--rename {item!r} is not DIR:ROW=NAME")
        renames[(where.get(Path(folder).resolve(), folder), row)] = new
    folders = []
    for f in args.folders:
        path = f / "results.json"
        try:
            folders.append((str(f), json.loads(path.read_text())))
        except FileNotFoundError:
            p.error(f"{path} does not exist; name folders written by `cntrain compare`")
        except json.JSONDecodeError as exc:
            p.error(f"{path} is not JSON ({exc.msg}, line {exc.lineno})")
    command = shlex.join(["cntrain", "compare-merge", *argv])
    try:
        res = merge(folders, renames, command, args.note)
        prepare_out(args.out, args.overwrite, False)
    except ValueError as exc:  # nothing written: one line
        sys.stderr.write(f"cntrain: error: {exc}\n")
        return 2
    write_folder(args.out, res, f"{res['task']}: {res['budget_evals']:,} critic evaluations, merged")
    print(f"wrote {args.out}: {', '.join(res['rows'])}; best peer {res['best_peer']}", flush=True)
    return 0
