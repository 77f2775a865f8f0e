"""``cntrain bench es``: milliseconds per generation of each ES peer of ``cntrain compare``,
EvoTorch's own tensor work against the blocked one (:mod:`cntrain.baselines.es_blocked`).

One generation = sample the population, score it (one vectorised forward of every solution on
``batch`` fresh inputs and one critic call), update the search distribution: ``searcher.step()``
as :func:`~cntrain.baselines.es.train_es` runs it, on the task's network and critic at its
tuned settings (``compare_methods.DEFAULTS``).  The rounds of all searchers are interleaved, so
a machine that gets busier or quieter affects them alike.  PGPE's "evotorch" row is EvoTorch's
own sampler too (``normal_`` on a strided view); CEM has no blocked version (its row is the
same code twice).  Needs ``pip install 'cntrain[peers]'``.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from typing import Any, cast

import torch

from .bench import time_ms

__all__ = ["bench_es"]


def bench_es(task: str = "ik", algorithms: Sequence[str] = ("snes", "cmaes", "pgpe", "cem"),
             batch: int | None = None, repeats: int = 5, calls: int = 10, seed: int = 0) -> dict[str, Any]:
    """Median milliseconds per generation of each of ``algorithms`` on ``task`` (its network,
    critic and tuned ES settings; ``batch``: inputs per fitness, None: the tuned one), EvoTorch's
    own (``evotorch``) and blocked (``blocked``), over ``repeats`` rounds of ``calls`` steps."""
    from ._extras import require_extra
    from .baselines import es
    from .compare_methods import default_settings
    from .compare_tasks import TASKS, build

    if task not in TASKS:
        raise ValueError(f"--task: unknown {task!r}; choose one of {', '.join(TASKS)}")
    bad = [a for a in algorithms if a not in es.ALGORITHMS]
    if bad or not algorithms:
        raise ValueError(f"--algorithms: unknown {bad or 'none'}; choose from {', '.join(es.ALGORITHMS)}")
    checked = [("--repeats", repeats), ("--calls", calls)] + ([] if batch is None else [("--batch", batch)])
    for flag, value in checked:
        if value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    evotorch = require_extra("evotorch", "peers", "cntrain bench es")
    logging.getLogger("evotorch").setLevel(logging.WARNING)  # its import logs to stdout, the JSON's
    ct = build(task)
    net, center = es.fresh_network(ct.task.make_network, seed)
    steps: dict[str, Callable[[], Any]] = {}
    settings: dict[str, Any] = {}
    for algorithm in algorithms:
        s = cast(es.ESSettings, default_settings(task, algorithm))
        s = s if batch is None else dataclasses.replace(s, batch=batch)
        es.check_settings(cast(es.Algorithm, algorithm), s)
        settings[algorithm] = dataclasses.asdict(s)
        for kind in ("evotorch", "blocked"):
            torch.manual_seed(seed)
            problem, _ = es.population_problem(net, ct.task.sample, ct.task.critic, s.batch, seed)
            searcher = es._searcher(cast(es.Algorithm, algorithm), problem, s, center, fast=kind == "blocked")
            steps[f"{algorithm}/{kind}"] = searcher.step
    ms = time_ms(steps, repeats, warmup=3, calls=calls)
    rows = {a: {"evotorch": ms[f"{a}/evotorch"], "blocked": ms[f"{a}/blocked"],
                "speedup": ms[f"{a}/evotorch"] / ms[f"{a}/blocked"]} for a in algorithms}
    return {"task": task, "params": center.numel(), "ms_per_generation": rows, "settings": settings,
            "repeats": repeats, "calls": calls, "threads": torch.get_num_threads(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__,
            "evotorch": evotorch.__version__}
