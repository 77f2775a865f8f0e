"""The methods of ``cntrain compare`` on one task and seed, each on the same budget of critic
evaluations (docs/compare.md): CNT (N = 3, 5), the EvoTorch searchers, REINFORCE and the
gradient oracle; with each method's tuning grid (at most 8 settings) and tuned defaults.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from .baselines.es import ALGORITHMS, ESSettings, train_es
from .baselines.reinforce import ReinforceSettings, train_reinforce
from .compare_core import CountedCritic, MethodRun, Tracker, val_error
from .compare_tasks import CompareTask
from .core.schedule import lr_at

__all__ = ["DEFAULTS", "GRIDS", "METHODS", "PEERS", "run_method", "train_cnt", "train_oracle"]

METHODS = ("cnt", "cnt5", "pgpe", "snes", "cem", "cmaes", "reinforce", "oracle")
PEERS = ("pgpe", "snes", "cem", "cmaes", "reinforce")
"""The methods a user would pick instead of CNT (``best_peer`` is chosen among them)."""

Settings = ESSettings | ReinforceSettings | None


def _es_grid(pgpe: bool) -> list[Settings]:
    lrs: list[float | None] = [0.005, 0.02] if pgpe else [None]
    return [ESSettings(64, batch, sd, lr) for batch in (32, 256) for sd in (0.01, 0.05) for lr in lrs]


GRIDS: dict[str, list[Settings]] = {
    "pgpe": _es_grid(True),  # 8: batch x stdev x ClipUp step
    "snes": _es_grid(False),  # 4: batch x stdev (SNES's own learning rates)
    "cem": _es_grid(False),
    "cmaes": _es_grid(False),
    "reinforce": [ReinforceSettings(lr, sd) for lr in (1e-3, 3e-4) for sd in (0.05, 0.3)],
}
"""Each method's tuning grid (CNT and the oracle: the task's recipe, untuned)."""

_ARM: dict[str, Settings] = {  # chosen by `--tune` on arm (docs/compare.md)
    "pgpe": ESSettings(64, 32, 0.01, 0.02), "snes": ESSettings(64, 32, 0.01), "cem": ESSettings(64, 32, 0.05),
    "cmaes": ESSettings(64, 32, 0.01), "reinforce": ReinforceSettings(1e-3, 0.3),
}
DEFAULTS: dict[str, dict[str, Settings]] = {
    "arm": _ARM,
    "ik": _ARM,  # not tuned on ik: arm's choices
}
"""Tuned settings per task and method (``--tune`` on its tuning seed); missing: :data:`FALLBACK`."""

FALLBACK: dict[str, Settings] = {"pgpe": ESSettings(64, 32, 0.01, 0.005), "snes": ESSettings(64, 32, 0.01),
                                 "cem": ESSettings(64, 32, 0.01), "cmaes": ESSettings(64, 32, 0.01),
                                 "reinforce": ReinforceSettings()}


def default_settings(task: str, method: str) -> Settings:
    """The setting ``method`` runs with on ``task`` without ``--tune``."""
    return DEFAULTS.get(task, {}).get(method, FALLBACK.get(method))


def train_cnt(ct: CompareTask, n: int, budget: int, seed: int, x_val: Tensor, points: int = 20) -> MethodRun:
    """CNT with ``n`` networks and the task's recipe for ``budget // (n * batch)`` steps; the
    curve is the best network's validation error, the result the best-validated network."""
    batch = int(ct.recipe["batch_size"])
    steps = max(1, budget // (n * batch))
    trainer = ct.task.trainer(n_networks=n, seed=seed, selection="best", quiet=True, **ct.recipe)
    tracker = Tracker(lambda net: val_error(ct.task.critic, net, x_val, ct.scale), budget, points)
    tracker.record(0, ct.scale * -max(trainer.validate(x_val)))

    def on_eval(step: int, scores: list[float], networks: list[nn.Module]) -> bool:
        tracker.record(step * n * batch, ct.scale * -max(scores))
        return False

    res = trainer.fit(ct.task.sample, max_steps=steps, val_inputs=x_val, eval_every=max(1, steps // points),
                      patience=None, on_eval=on_eval)
    net = res.network.eval()
    return MethodRun(net, steps * n * batch, tracker.wall(), list(tracker.curve), {"steps": float(steps)})


def train_oracle(ct: CompareTask, budget: int, seed: int, x_val: Tensor, points: int = 20) -> MethodRun:
    """Backprop through the critic: maximise its mean with Adam and the recipe's rate and
    schedule for ``budget // batch`` steps (each step scores ``batch`` outputs)."""
    batch = int(ct.recipe["batch_size"])
    steps = max(1, budget // batch)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = ct.task.make_network()
    lr = float(ct.recipe["lr"])
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    counted, gen = CountedCritic(ct.task.critic), torch.Generator().manual_seed(seed)
    tracker = Tracker(lambda m: val_error(ct.task.critic, m, x_val, ct.scale), budget, points)
    tracker.measure(0, net)
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = lr_at(step, steps, lr, ct.recipe["lr_schedule"], ct.recipe["lr_final"], 0)
        x = ct.task.sample(batch, gen)
        loss = -counted(x, net(x).unsqueeze(0)).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if tracker.due(counted.evals):
            tracker.measure(counted.evals, net)
    return tracker.finish(counted.evals, net, {"steps": float(steps)})


def run_method(ct: CompareTask, method: str, budget: int, seed: int, x_val: Tensor,
               settings: Settings = None, points: int = 20) -> MethodRun:
    """Train ``method`` on ``ct`` for ``budget`` evaluations from seed ``seed``."""
    def score(net: nn.Module) -> float:
        return val_error(ct.task.critic, net, x_val, ct.scale)

    t = ct.task
    if method in ("cnt", "cnt5"):
        return train_cnt(ct, 3 if method == "cnt" else 5, budget, seed, x_val, points)
    if method == "oracle":
        if not ct.differentiable:
            raise ValueError(f"the oracle needs a differentiable critic; {t.name}'s is not")
        return train_oracle(ct, budget, seed, x_val, points)
    settings = settings if settings is not None else default_settings(t.name, method)
    if method in ALGORITHMS:
        assert isinstance(settings, ESSettings)
        return train_es(method, t.make_network, t.sample, t.critic, budget=budget,
                        settings=settings, seed=seed, score=score, points=points)
    if method == "reinforce":
        assert isinstance(settings, ReinforceSettings)
        return train_reinforce(t.make_network, t.sample, t.critic, budget=budget, settings=settings,
                               seed=seed, score=score, points=points)
    raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")


def tune(ct: CompareTask, method: str, budget: int, seed: int, x_val: Tensor,
         log: Callable[[str], None]) -> tuple[Settings, list[dict[str, Any]]]:
    """Try every setting of ``method``'s grid on ``seed``; the one of lowest final validation
    error wins (ties: the first).  Returns it and the record of every try."""
    tried: list[dict[str, Any]] = []
    best, best_err = None, math.inf
    for s in GRIDS.get(method, []):
        run = run_method(ct, method, budget, seed, x_val, s)
        err = val_error(ct.task.critic, run.network, x_val, ct.scale)
        tried.append({"settings": vars(s) if s is not None else None, "val_error": err, "wall_s": run.wall_s})
        log(f"  tune {method} {s}: val {err:.4g} ({run.wall_s:.1f} s)")
        if err < best_err:
            best, best_err = s, err
    return best, tried
