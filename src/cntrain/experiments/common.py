"""Shared plumbing of the paper experiments: output folders, results files, tables, plots.

Every experiment writes the same layout into its ``--out`` folder:

* ``results.json`` -- ``{"experiment", "budget", "metric", "unit", "rows": {name:
  {"mean", "std", ...}}, "paper": {...}, "wall_s", "config", "machine"}`` (``machine``:
  :func:`machine`: floats may differ between CPUs and thread counts);
* ``table.md`` -- our numbers beside the paper's;
* ``config.json`` -- the full configuration of the run;
* plots (PNG), ``checkpoints/`` and TensorBoard logs under ``tb/``.

Results files are written at the very end, each atomically, so a failed or
interrupted run never leaves a ``results.json`` behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import shutil
import statistics
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

from ..core.checkpoint import atomic_write_text

if TYPE_CHECKING:
    from ..core.state import FitResult
    from ..core.trainer import CollaborativeTrainer

__all__ = ["preset", "prepare_out", "MARKER", "derive_seed", "SEED_STREAMS", "TEST_SEED", "to_jsonable",
           "write_json", "aggregate_seeds", "markdown_table", "plot_curves", "neg_log_error", "RunOptions",
           "TrainingFields", "training_checks", "seed_check", "SEED_LIMIT", "require", "output_folder",
           "Recipe", "Recipes", "recipe_check", "explore_checks", "machine", "fit_resumable"]


Recipe = Literal["paper", "recommended"]  # paper: the paper's design; recommended: beyond it (README)
Recipes = Mapping[str, Mapping[str, Mapping[str, Any]]]  # recipe -> budget -> field values


def preset(cls: type[Any], budgets: Mapping[str, Mapping[str, Any]], budget: str,
           recipes: Recipes | None = None, recipe: str = "paper", **overrides: Any) -> Any:
    """Config ``cls()`` with the preset of ``budget``, then (for an experiment with named
    ``recipes``) ``recipe``'s settings for that budget, then ``overrides`` on top."""
    if budget not in budgets:
        raise ValueError(f"unknown budget {budget!r}; choose one of {sorted(budgets)}")
    named: dict[str, Any] = {}
    if recipes is not None:
        if recipe not in recipes:
            raise ValueError(f"unknown recipe {recipe!r}; choose one of {sorted(recipes)} (--recipe)")
        named = {"recipe": recipe, **recipes[recipe][budget]}
    elif recipe != "paper":
        raise ValueError(f"{cls.__name__} has no named recipes (--recipe {recipe!r})")
    return dataclasses.replace(cls(), **{"budget": budget, **budgets[budget], **named, **overrides})


def recipe_check(recipe: str, recipes: Recipes) -> tuple[bool, str]:
    """``(ok, message)``: ``recipe`` names one of ``recipes`` (for a config built without :func:`preset`)."""
    return recipe in recipes, f"--recipe must be {'|'.join(recipes)}"


def explore_checks(sigma: float, samples: int) -> list[tuple[bool, str]]:
    """``(ok, message)`` checks of ``--explore-sigma`` and ``--explore-samples`` (the trainer's
    ``explore_sigma`` / ``explore_samples``), for every experiment that offers them."""
    return [(sigma >= 0, "--explore-sigma must be >= 0 (0: off)"),
            (samples >= 1 and (samples == 1 or sigma > 0),
             "--explore-samples must be >= 1, and > 1 only with --explore-sigma > 0")]


MARKER = ".cntrain-run"
"""File in every output folder cntrain makes: ``--overwrite`` replaces only folders that hold it."""


RESUME_FREE = ("resume", "overwrite", "quiet", "out")
"""Config fields that may differ between a run and its ``--resume`` (``out``: the same folder,
perhaps spelt otherwise)."""


def _check_resume(out: Path, config: Mapping[str, Any] | None) -> None:
    """``--resume`` needs a cntrain folder with checkpoints, run with the same settings as ``config``
    (its ``config.json``; the fields of :data:`RESUME_FREE` may differ)."""
    if not (out / MARKER).is_file():
        if out.is_dir() and any(out.iterdir()):
            raise ValueError(f"output folder {str(out)!r} holds no cntrain run to --resume; check --out")
        raise ValueError(f"nothing to resume in {str(out)!r}: no cntrain run there — run without --resume")
    ck = out / "checkpoints"
    if not ck.is_dir() or not any(ck.iterdir()):
        raise ValueError(f"nothing to resume in {str(out)!r}: no checkpoints/ — run without --resume "
                         "(with --overwrite to replace the folder)")
    saved_file = out / "config.json"
    if config is None or not saved_file.is_file():
        return
    try:
        saved = json.loads(saved_file.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"--resume: cannot read {str(saved_file)!r} ({exc}); run with --overwrite") from None
    new = json.loads(json.dumps(to_jsonable(config)))
    if not isinstance(saved, dict):
        saved = {}
    diff = sorted(k for k in set(saved) | set(new) if k not in RESUME_FREE and saved.get(k) != new.get(k))
    if diff:
        flags = ", ".join(f"--{k.replace('_', '-')} (was {saved.get(k)!r}, now {new.get(k)!r})" for k in diff)
        raise ValueError(f"--resume: {str(out)!r} was run with other settings: {flags}; pass the same "
                         "flags as that run, or --overwrite to start again")


def prepare_out(out: Path, overwrite: bool, resume: bool, config: Mapping[str, Any] | None = None) -> bool:
    """Check (before any work) and make the output folder; True if this call created it.

    ``overwrite`` removes an existing folder only if cntrain made it (it holds :data:`MARKER`);
    any other non-empty folder is refused and nothing in it is touched.  ``resume`` needs a
    cntrain folder with ``checkpoints/``, run with the same ``config`` (when given; see
    :data:`RESUME_FREE`)."""
    if overwrite and resume:
        raise ValueError("pass either --overwrite (start again) or --resume (continue), not both")
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {str(out)!r} is a file; choose a folder with --out")
    if resume:
        _check_resume(out, config)
    if out.exists() and any(out.iterdir()):
        ours = (out / MARKER).is_file()
        if overwrite and not ours:
            raise ValueError(
                f"output folder {str(out)!r} was not written by cntrain (no {MARKER} file); "
                "--overwrite never deletes it: choose another --out"
            )
        if resume and not ours:
            raise ValueError(f"output folder {str(out)!r} holds no cntrain run to --resume; check --out")
        if overwrite:
            shutil.rmtree(out)
        elif not resume:
            raise ValueError(
                f"output folder {str(out)!r} already exists; pass --overwrite to replace it, "
                "--resume to continue it, or another --out"
            )
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by cntrain; `--overwrite` may replace this folder\n")
    return created


TEST_SEED = 2019
"""Seed of every fixed test set (independent of the training seed, the same for every run)."""

# stream -> (offset, multiplier): the generator seed of a stream is offset + multiplier * seed + index.
# The one place where an experiment's seeds for its other random draws come from.
SEED_STREAMS: dict[str, tuple[int, int]] = {
    "val_inputs": (10_000, 1),  # validation inputs (griewank, fk, ik)
    "pendulum_val_states": (1_000_003, 1),  # validation states of the 25-step critic
    "pendulum_val_episodes": (2_000_003, 1),  # reset-like starts of the simulated validation episodes
    "drum_train": (1000, 1),  # training rhythms
    "drum_val": (2000, 1),  # validation rhythms (index 1: the metric patterns)
    "drum_replay": (5000, 100),  # replayed rhythms of a stage (index: the stage)
}


def derive_seed(seed: int, stream: str, index: int = 0) -> int:
    """The seed of ``stream``'s generator for a run of seed ``seed`` (see :data:`SEED_STREAMS`):
    each random draw of an experiment has its own stream, apart from training and from the others."""
    if stream not in SEED_STREAMS:
        raise KeyError(f"unknown seed stream {stream!r}; add it to SEED_STREAMS")
    offset, multiplier = SEED_STREAMS[stream]
    return offset + multiplier * seed + index


def to_jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def machine() -> dict[str, Any]:
    """Where a run's numbers were made: the CPU, the SIMD level torch's kernels dispatch to
    (e.g. AVX2, AVX512), threads and versions.  Kernels for another SIMD level or thread count
    may round differently, and a training run that ranks on those floats then goes elsewhere;
    recorded so that a run that does not repeat can be traced (docs/pendulum.md)."""
    import platform

    import numpy
    import torch

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info: dict[str, Any] = {"cpu": cpu, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                            "torch_threads": torch.get_num_threads(), "python": platform.python_version(),
                            "torch": torch.__version__, "numpy": numpy.__version__}
    with contextlib.suppress(ImportError):
        import numba

        info["numba"] = numba.__version__
    return info


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2) + "\n")


def aggregate_seeds(per_seed: Sequence[Mapping[str, Mapping[str, float]]]) -> dict[str, dict[str, Any]]:
    """Rows over seeds: ``mean``/``std`` are averages of the per-seed figures; with
    several seeds, ``mean_across_seeds``/``std_across_seeds`` describe the spread of
    the per-seed means, and ``per_seed`` lists them."""
    rows: dict[str, dict[str, Any]] = {}
    for name in per_seed[0]:
        means = [s[name]["mean"] for s in per_seed]
        row: dict[str, Any] = {
            "mean": statistics.fmean(means),
            "std": statistics.fmean(s[name]["std"] for s in per_seed),
            "seeds": len(per_seed),
        }
        for key in per_seed[0][name]:
            if key not in ("mean", "std"):
                row[key] = statistics.fmean(float(s[name][key]) for s in per_seed)
        if len(per_seed) > 1:
            row["mean_across_seeds"] = statistics.fmean(means)
            row["std_across_seeds"] = statistics.stdev(means)
            row["per_seed"] = means
        rows[name] = row
    return rows


def neg_log_error(val_score: Sequence[Sequence[float]], i: int) -> list[float]:
    """Curve values ``-log(error)`` of network ``i`` from validation scores ``= -error``
    (the paper's Figures 3-5 axis)."""
    return [-math.log(max(-row[i], 1e-12)) for row in val_score]


def _fmt(x: float | None, digits: int) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def markdown_table(
    title: str, rows: Mapping[str, Mapping[str, Any]], paper: Mapping[str, Mapping[str, float]],
    labels: Mapping[str, str], unit: str, digits: int = 3, notes: Sequence[str] = (),
    extra: Mapping[str, str] | None = None,
) -> str:
    """Our mean/std beside the paper's, one line per method (``labels``: key -> shown name);
    ``extra``: more of our columns, header -> row key (missing values show as a dash)."""
    multi = any("std_across_seeds" in r for r in rows.values())
    head = ["method", f"ours mean ({unit})", "ours std", *(extra or {})]
    if multi:
        head.append("across seeds (mean ± std)")
    head += ["paper mean", "paper std"]
    lines = [f"# {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, label in labels.items():
        r, p = rows.get(key), paper.get(key, {})
        cells = [label, _fmt(r["mean"] if r else None, digits), _fmt(r["std"] if r else None, digits)]
        cells += [_fmt(r.get(key) if r else None, digits) for key in (extra or {}).values()]
        if multi:
            cells.append(f"{r['mean_across_seeds']:.{digits}f} ± {r['std_across_seeds']:.{digits}f}"
                         if r and "std_across_seeds" in r else "—")
        cells += [_fmt(p.get("mean"), digits), _fmt(p.get("std"), digits)]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def plot_curves(
    path: Path, curves: Mapping[str, tuple[Sequence[float], Sequence[float]]], xlabel: str, ylabel: str,
    title: str, references: Mapping[str, float] | None = None,
) -> None:
    """Line plot of ``label -> (x, y)`` saved as PNG; ``references``: labelled dashed levels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for label, (x, y) in curves.items():
        ax.plot(x, y, label=label, lw=1.4)
    for (label, level), color in zip((references or {}).items(), ("0.35", "0.6", "0.8"), strict=False):
        ax.axhline(level, ls="--", lw=1, color=color, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


Budget = Literal["quick", "paper"]


@dataclasses.dataclass
class RunOptions:
    """Fields every experiment config starts with (tyro turns each into a flag)."""

    budget: Budget = "paper"
    """quick (a few minutes on 2 CPU cores) or paper (the full run)."""
    out: Path = Path("runs/experiment")
    """Output folder for results.json, table.md, plots, config.json."""
    seed: int = 0
    """Seed of the run (the first seed, where there are several)."""
    overwrite: bool = False
    """Replace an existing output folder."""
    resume: bool = False
    """Continue an interrupted run in the same output folder from its checkpoints."""
    quiet: bool = False
    """No progress bars."""


class TrainingFields(Protocol):
    """Config fields that every CNT experiment has (checked by :func:`training_checks`); read-only,
    so a config may also provide one as a property (IK: no plateau stop, widths from ``sizes``)."""

    @property
    def n_networks(self) -> int: ...
    @property
    def batch_size(self) -> int: ...
    @property
    def lr(self) -> float: ...
    @property
    def lr_final(self) -> float: ...
    @property
    def max_steps(self) -> int: ...
    @property
    def eval_every(self) -> int: ...
    @property
    def patience(self) -> int | None: ...
    @property
    def hidden(self) -> tuple[int, ...]: ...


def training_checks(cfg: TrainingFields) -> list[tuple[bool, str]]:
    """``(ok, message)`` for the shared training fields, for :func:`require`."""
    return [
        (cfg.n_networks >= 2, "--n-networks must be >= 2 (paper: 3)"),
        (cfg.batch_size >= 1, "--batch-size must be >= 1"),
        (cfg.lr > 0 and math.isfinite(cfg.lr), "--lr must be a positive number"),
        (0 <= cfg.lr_final <= cfg.lr, "--lr-final must be in [0, lr]"),
        (cfg.max_steps >= 1 and cfg.eval_every >= 1, "--max-steps and --eval-every must be >= 1"),
        (cfg.patience is None or cfg.patience >= 1, "--patience must be >= 1 (or None)"),
        (len(cfg.hidden) >= 1 and min(cfg.hidden) >= 1, "--hidden needs widths >= 1"),
    ]


SEED_LIMIT = 2**32
"""Seeds of the experiments (``--seed``, evaluation seeds) lie in ``[0, SEED_LIMIT)``, so that every
derived seed (:func:`derive_seed`) is valid for torch, numpy and gymnasium."""


def seed_check(seed: int, count: int = 1, flag: str = "--seed") -> tuple[bool, str]:
    """``(ok, message)``: the seeds ``seed .. seed + count - 1`` lie in ``[0, SEED_LIMIT)``."""
    ok = isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed and seed + count <= SEED_LIMIT
    span = f" and {flag} + {count - 1}" if count > 1 else ""
    return ok, f"{flag} must be an integer >= 0{span} below 2**32, got {seed!r}"


def require(budget: str, budgets: Mapping[str, Any], checks: Sequence[tuple[bool, str]]) -> None:
    """Raise ``ValueError`` with the message of the first failed check (budget first)."""
    if budget not in budgets:
        raise ValueError(f"unknown budget {budget!r}; choose one of {sorted(budgets)}")
    for ok, msg in checks:
        if not ok:
            raise ValueError(msg)


@contextlib.contextmanager
def output_folder(cfg: RunOptions) -> Iterator[float]:
    """Prepare ``cfg.out`` (see :func:`prepare_out`: a refused ``--resume`` changes nothing there),
    write ``config.json`` and yield the start time; an exception inside removes a folder this
    call created (a failed run leaves nothing behind), while Ctrl-C (``KeyboardInterrupt``) keeps
    it with its checkpoints."""
    created = prepare_out(cfg.out, cfg.overwrite, cfg.resume, dataclasses.asdict(cfg))
    write_json(cfg.out / "config.json", cfg)
    try:
        yield time.perf_counter()
    except Exception:
        if created:
            shutil.rmtree(cfg.out, ignore_errors=True)
        raise


def fit_resumable(trainer: CollaborativeTrainer, inputs: Any, path: Path, resume: bool,
                  checkpoint_every: int, **fit: Any) -> FitResult:
    """``trainer.fit(inputs, **fit)`` checkpointed to ``path``; with ``resume`` a fresh trainer first
    restores ``path`` if it exists.  Ctrl-C (``stop_reason="interrupted"``) raises
    ``KeyboardInterrupt("checkpoint saved to PATH")``, which the CLI turns into the rerun advice."""
    if resume and trainer.step == 0 and path.exists():
        trainer.restore(path)
    result = trainer.fit(inputs, checkpoint_path=path, checkpoint_every=checkpoint_every, **fit)
    if result.stop_reason == "interrupted":
        raise KeyboardInterrupt(f"checkpoint saved to {path}")
    return result
