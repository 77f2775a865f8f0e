"""The grid of a sweep (:mod:`cntrain.sweep`): ``--set KEY=V1,V2`` parsed against an experiment's
config dataclass, one config per (setting, seed) trial, and each trial's status from its folder.

Keys are config fields (nested dataclass fields by dotted keys); values take the field's type:
numbers, ``true``/``false``, ``None`` for an optional field, a Literal's choices, and tuples as
``[a,b]`` (``hidden=[200,200],[64,64]``: two values).  A trial's name, and its folder under
``DIR/trials/``, is ``key=value,...-seed<S>`` over every ``--set`` key in the order given.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import os
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .experiments import Experiment
from .experiments.common import MARKER, RESUME_FREE, to_jsonable

__all__ = ["RESERVED", "Trial", "parse_sets", "plan", "format_value", "read_json"]

RESERVED = {"out": "--out", "seed": "--seed", "seeds": "--seeds", "budget": "--budget", "overwrite": "",
            "resume": "", "quiet": ""}
"""Config fields the sweep sets itself (each trial is one seed, written into its own folder)."""


@dataclasses.dataclass
class Trial:
    """One (setting, seed) of the grid: its config (``out``: its own folder) and what to do with it."""

    name: str
    setting: str
    values: dict[str, Any]
    seed: int
    cfg: Any
    status: str  # finished (skipped) | new | restart (an unfinished folder) | resume (from its checkpoints)


def _fields(cls: type) -> dict[str, tuple[Any, type | None]]:
    """Settable dotted keys of config class ``cls`` -> (type, None); nested dataclasses are walked."""
    hints, out = typing.get_type_hints(cls), {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            out.update({f"{f.name}.{k}": v for k, v in _fields(tp).items()})
        else:
            out[f.name] = (tp, None)
    return out


def _split(text: str) -> list[str]:
    """``a,[b,c],d`` -> ``['a', '[b,c]', 'd']``: commas inside brackets belong to one value."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    return [*parts, cur]


def _convert(text: str, tp: Any, key: str) -> Any:
    """The value ``text`` as type ``tp`` (field ``key``); ``ValueError`` naming the key and the type."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    bad = ValueError(f"--set {key}: {text!r} is not a valid {getattr(tp, '__name__', None) or tp}")
    if origin in (typing.Union, types.UnionType):
        if text.lower() == "none" and type(None) in args:
            return None
        for arg in (a for a in args if a is not type(None)):
            with contextlib.suppress(ValueError):
                return _convert(text, arg, key)
        raise bad
    if origin is typing.Literal:
        for choice in args:
            if str(choice) == text:
                return choice
        raise ValueError(f"--set {key}: {text!r} is not one of {', '.join(map(str, args))}")
    if origin in (tuple, list):
        items = _split(text[1:-1]) if text.startswith("[") and text.endswith("]") else [text]
        items = [] if items == [""] else items
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(items) != len(args):
                raise ValueError(f"--set {key}: {text!r} needs {len(args)} values, as [a,b]")
            return tuple(_convert(i, a, key) for i, a in zip(items, args, strict=True))
        conv = [_convert(i, args[0] if args else str, key) for i in items]
        return tuple(conv) if origin is tuple else conv
    if tp is bool:
        if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
            raise bad
        return text.lower() in ("true", "1", "yes")
    try:
        if tp is int:
            value = float(text) if any(c in text for c in ".eE") else int(text)
            if isinstance(value, float) and not value.is_integer():
                raise bad
            return int(value)
        if tp in (float, str, Path):
            return tp(text)
    except ValueError:
        raise bad from None
    raise ValueError(f"--set {key}: field type {tp} cannot be set from the command line")


def parse_sets(exp: Experiment, items: Sequence[str]) -> dict[str, list[Any]]:
    """``["lr=1e-3,3e-4", ...]`` -> ``{"lr": [0.001, 0.0003]}``, keys and values checked against
    the experiment's config class (``recipe``: a named recipe where it has them)."""
    fields = {k: v for k, v in _fields(exp.config).items() if k not in RESERVED}
    valid = ", ".join(sorted(fields))
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not text:
            raise ValueError(f"--set {item!r}: write KEY=V1,V2 (valid keys: {valid})")
        if key in RESERVED:
            use = f"pass {RESERVED[key]}" if RESERVED[key] else "the sweep sets it"
            raise ValueError(f"--set {key}: {use}, not --set (valid keys: {valid})")
        if key not in fields:
            raise ValueError(f"--set: unknown key {key!r} for {exp.name}; valid keys: {valid}")
        if key in grid:
            raise ValueError(f"--set {key} given twice; list all its values once: {key}=V1,V2")
        values = [_convert(v.strip(), fields[key][0], key) for v in _split(text)]
        if len({format_value(v) for v in values}) < len(values):
            raise ValueError(f"--set {key} lists a value twice: {text}")
        grid[key] = values
    return grid


def format_value(v: Any) -> str:
    """``v`` as written in a trial name (tuples as ``[a,b]``; no path separators)."""
    if isinstance(v, (tuple, list)):
        return "[" + ",".join(format_value(x) for x in v) + "]"
    return str(v).replace(os.sep, "_").replace(" ", "_")


def _replace(obj: Any, key: str, value: Any) -> Any:
    head, _, rest = key.partition(".")
    return dataclasses.replace(obj, **{head: _replace(getattr(obj, head), rest, value) if rest else value})


def _config_json(cfg: Any) -> dict[str, Any]:
    data = json.loads(json.dumps(to_jsonable(cfg)))
    return {k: v for k, v in data.items() if k not in RESUME_FREE}


def read_json(path: Path) -> Any:
    """The JSON content of ``path``, or None where it is missing or unreadable."""
    with contextlib.suppress(OSError, ValueError):
        return json.loads(path.read_text())
    return None


def plan(exp: Experiment, budget: str, seeds: int, first_seed: int, grid: dict[str, list[Any]],
         out: Path) -> list[Trial]:
    """Every (setting, seed) trial with its config, checked (``validate``) before any work, and its
    status from its folder: ``finished`` (results.json of the same config), ``resume`` (checkpoints
    of the same config), ``restart`` (an unfinished cntrain folder) or ``new``."""
    validate = getattr(exp.module, "validate", None)
    trials = []
    for combo in itertools.product(*grid.values()):
        values = dict(zip(grid, combo, strict=True))
        setting = ",".join(f"{k}={format_value(v)}" for k, v in values.items()) or "default"
        recipe = {"recipe": values["recipe"]} if "recipe" in values else {}
        base = exp.config_for(budget, **recipe)
        for key, value in values.items():
            base = _replace(base, key, value) if key != "recipe" else base
        for seed in range(first_seed, first_seed + seeds):
            name = f"{setting}-seed{seed}"
            folder = (out / "trials" / name).absolute()
            if len(name) > 200:
                raise ValueError(f"trial name {name[:40]!r}... is too long for a folder; sweep fewer keys")
            cfg = dataclasses.replace(base, out=folder, seed=seed, quiet=True,
                                      **({"seeds": 1} if hasattr(base, "seeds") else {}))
            if validate is not None:
                try:
                    validate(cfg)
                except ValueError as exc:
                    raise ValueError(f"setting {setting}: {exc}") from None
            trials.append(Trial(name, setting, values, seed, cfg, _status(folder, cfg)))
    return trials


def _status(folder: Path, cfg: Any) -> str:
    if not folder.exists():
        return "new"
    if not (folder / MARKER).is_file():
        raise ValueError(f"trial folder {str(folder)!r} was not written by cntrain; choose another --out")
    want = _config_json(cfg)
    results = read_json(folder / "results.json")
    if isinstance(results, dict):
        saved = _config_json(results.get("config", {}))
        if saved == want:
            return "finished"
        diff = ", ".join(f"{k} (was {saved.get(k)!r}, now {want.get(k)!r})"
                         for k in sorted(set(saved) | set(want)) if saved.get(k) != want.get(k))
        raise ValueError(f"trial folder {str(folder)!r} holds a finished trial of other settings: {diff}; "
                         "choose another --out")
    saved_cfg = read_json(folder / "config.json")
    ck = folder / "checkpoints"
    same = isinstance(saved_cfg, dict) and _config_json(saved_cfg) == want
    return "resume" if same and ck.is_dir() and any(ck.iterdir()) else "restart"
