"""The sweep's report (:mod:`cntrain.sweep`): per setting, mean and std across seeds of every numeric
field of every row of the trials' ``results.json``, the objective that ranks the settings, the
best one, and ``table.md``."""

from __future__ import annotations

import fnmatch
import statistics
from pathlib import Path
from typing import Any

from .sweep_grid import Trial, format_value, read_json

__all__ = ["OBJECTIVES", "aggregate", "table"]

OBJECTIVES: dict[str, tuple[str, str]] = {
    "griewank": ("theta*.mean", "min"), "fk": ("theta*.mean", "min"), "ik": ("cnt_best@*.mean", "min"),
    "pendulum": ("theta*.mean", "max"), "drum": ("theta*.sim", "max"), "reacher": ("theta*.mean", "max"),
}
"""Experiment -> (default ``--objective`` ROW.FIELD, averaged over the rows ROW matches; ``--mode``);
an experiment not listed: ``theta*.mean``, min."""


def _stats(values: list[float]) -> dict[str, Any]:
    return {"mean": statistics.fmean(values), "std": statistics.stdev(values) if len(values) > 1 else None,
            "n": len(values), "per_seed": values}


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def aggregate(trials: list[Trial], objective: str, mode: str) -> dict[str, Any]:
    """Per setting, mean / std across seeds of every numeric field of every results.json row, and
    of ``objective`` (``ROW.FIELD``, ROW a pattern averaged over its rows); the best setting among
    those with every seed finished."""
    row_pat, _, field = objective.rpartition(".")
    settings: dict[str, dict[str, Any]] = {}
    for t in trials:
        s = settings.setdefault(t.setting, {"values": t.values, "trials": [], "per_seed": []})
        res = read_json(Path(t.cfg.out) / "results.json")
        s["trials"].append({"name": t.name, "seed": t.seed, "folder": str(t.cfg.out),
                            "finished": isinstance(res, dict),
                            "wall_s": res.get("wall_s") if isinstance(res, dict) else None})
        if isinstance(res, dict):
            s["per_seed"].append(res.get("rows", {}))
            s.setdefault("metric", (res.get("metric"), res.get("unit")))
    for s in settings.values():
        per_seed, rows = s.pop("per_seed"), {}
        for row in dict.fromkeys(k for r in per_seed for k in r):
            fields = dict.fromkeys(k for r in per_seed if isinstance(r.get(row), dict)
                                   for k, v in r[row].items() if _number(v) and k != "seeds")
            rows[row] = {f: _stats([float(r[row][f]) for r in per_seed
                                    if _number(r.get(row, {}).get(f))]) for f in fields}
        s["rows"] = {k: v for k, v in rows.items() if v}
        obj = []
        for r in per_seed:
            picked = [float(v[field]) for k, v in r.items()
                      if fnmatch.fnmatchcase(k, row_pat) and isinstance(v, dict) and _number(v.get(field))]
            if picked:
                obj.append(statistics.fmean(picked))
        s["objective"] = _stats(obj) if obj else None
        s["complete"] = bool(per_seed) and len(obj) == len(s["trials"])
    ranked = [k for k, s in settings.items() if s["complete"]]
    sign = 1 if mode == "min" else -1
    best = min(ranked, key=lambda k: sign * settings[k]["objective"]["mean"]) if ranked else None
    return {"objective": objective, "mode": mode, "settings": settings, "best": best}


def _cell(stats: dict[str, Any] | None) -> str:
    if not stats:
        return "—"
    std = "" if stats["std"] is None else f" ± {stats['std']:.2g}"
    return f"{stats['mean']:.4g}{std}"


def table(experiment: str, budget: str, seeds: list[int], grid: dict[str, list[Any]],
          agg: dict[str, Any]) -> str:
    """The sweep's table.md: one line per setting, one column per reported row (mean ± std across
    seeds of the row's ``mean``; rows without one: each numeric field)."""
    settings = agg["settings"]
    cols: dict[str, tuple[str, str]] = {}
    for s in settings.values():
        for row, fields in s["rows"].items():
            for f in (["mean"] if "mean" in fields else list(fields)):
                cols.setdefault(row if f == "mean" else f"{row}.{f}", (row, f))
    varying = [k for k, v in grid.items() if len(v) > 1]
    fixed = ", ".join(f"{k}={format_value(v[0])}" for k, v in grid.items() if len(v) == 1)
    metric = next((s["metric"] for s in settings.values() if "metric" in s), (None, None))
    head = ["setting", "seeds", *cols, f"objective ({agg['objective']}, {agg['mode']})"]
    lines = [f"# Sweep: {experiment}, budget {budget}", "",
             f"Cells: mean ± std across seed{'s' * (len(seeds) > 1)} {', '.join(map(str, seeds))} of each "
             "row's mean"
             + (f" ({metric[0]}, {metric[1]})" if metric[0] else "")
             + (f"; every trial: {fixed}" if fixed else "") + ".", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in settings.items():
        label = ",".join(f"{k}={format_value(s['values'][k])}" for k in varying) or name
        n = sum(t["finished"] for t in s["trials"])
        cells = [label + (" **(best)**" if name == agg["best"] else ""), f"{n}/{len(s['trials'])}"]
        cells += [_cell(s["rows"].get(row, {}).get(f)) for row, f in cols.values()]
        lines.append("| " + " | ".join([*cells, _cell(s["objective"])]) + " |")
    best, verdict = agg["best"], "Best setting: none (no setting has every seed finished)"
    if best:
        label = ",".join(f"{k}={format_value(settings[best]['values'][k])}" for k in varying) or best
        verdict = f"Best setting: {label} ({_cell(settings[best]['objective'])}; folders trials/{best}-seed*)"
    lines += ["", verdict, ""]
    return "\n".join(lines)
