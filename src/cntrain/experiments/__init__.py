"""The paper's experiments, one module per table, registered by name.

Each module defines a config dataclass (its defaults: the paper's design), ``config_for(budget,
...)`` (the budget presets, and named recipes where the experiment has them) and ``run(cfg)``,
which writes ``results.json``, ``table.md``, ``config.json`` and plots into ``cfg.out``.  Modules
are imported only when asked for (:func:`load_experiment`), so ``cntrain --help`` stays fast and a
missing optional dependency concerns only the experiment that needs it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from .._extras import MissingExtraError, extra_for

__all__ = ["EXPERIMENTS", "Experiment", "load_experiment"]

# name -> (module under cntrain.experiments, config class name, one-line summary).
# Adding a task: one task module, one experiment module and one line here (CONTRIBUTING.md).
EXPERIMENTS: dict[str, tuple[str, str, str]] = {
    "griewank": ("griewank", "GriewankConfig", "paper Table 1: regression of the 1-D Griewank function"),
    "fk": ("fk", "FKConfig", "paper Table 2: Sawyer forward kinematics"),
    "ik": ("ik", "IKConfig", "paper Table 3: Sawyer inverse kinematics"),
    "pendulum": ("pendulum", "PendulumConfig", "paper Tables 4-5: inverted pendulum (Pendulum-v1)"),
    "drum": ("drum", "DrumExperimentConfig", "paper Table 6: robotic drum strikes"),
    "reacher": ("reacher", "ReacherConfig", "beyond the paper: the pendulum's protocol on MuJoCo Reacher-v5"),
}


@dataclass(frozen=True)
class Experiment:
    """A loaded experiment: its config class, preset builder and runner."""

    name: str
    config: type[Any]
    config_for: Any
    run: Any
    module: ModuleType


def load_experiment(name: str) -> Experiment:
    """Import experiment ``name``; a missing optional dependency raises
    :class:`~cntrain._extras.MissingExtraError` (an ``ImportError``) naming the ``paper`` extra."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of {', '.join(sorted(EXPERIMENTS))}")
    module_name, cls_name, _ = EXPERIMENTS[name]
    try:
        module = importlib.import_module(f"{__name__}.{module_name}")
    except ModuleNotFoundError as exc:
        if not exc.name or exc.name.split(".")[0] == "cntrain":
            raise  # one of our modules is missing: a bug, not an extra
        package = extra_for(exc.name)[0]
        raise MissingExtraError(
            f"cntrain reproduce {name} needs {package}: pip install 'cntrain[paper]'"
        ) from exc
    return Experiment(name, getattr(module, cls_name), module.config_for, module.run, module)
