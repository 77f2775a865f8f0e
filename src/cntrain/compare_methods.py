"""The methods of ``cntrain compare`` on one task and seed, each on the same budget of critic
evaluations (docs/compare.md): CNT (N = 3, 5), the EvoTorch searchers, REINFORCE, the gradient
oracle, the combination ``cnt_snes`` (CNT for half the budget, then SNES from CNT's network) and,
on the pendulum, Stable-Baselines3's DDPG/TD3/SAC (counted in environment steps); with each
method's tuning grid (at most 8 settings) and tuned defaults.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, cast

import torch
from torch import Tensor, nn

from .baselines import es, reinforce
from .baselines.es import ALGORITHMS, ESSettings, train_es
from .baselines.reinforce import ReinforceSettings, train_reinforce
from .compare_core import CountedCritic, MethodRun, Tracker
from .compare_tasks import CompareTask
from .core.schedule import lr_at

__all__ = ["DEFAULTS", "DEFAULT_METHODS", "EXTENDED", "GRIDS", "METHODS", "PEERS", "SB3", "CNTSettings",
           "check_method_settings", "cnt_recipe", "run_method", "settings_record", "train_cnt",
           "train_cnt_es", "train_oracle", "train_sb3_row"]

METHODS = ("cnt", "cnt5", "pgpe", "snes", "cem", "cmaes", "reinforce", "oracle", "cnt_snes",
           "ddpg", "td3", "sac")
PEERS = ("pgpe", "snes", "cem", "cmaes", "reinforce")
"""The methods a user would pick instead of CNT on the same critic (``best_peer`` is chosen among
them; the SB3 rows learn from environment steps, not critic evaluations, and stand apart)."""
SB3 = ("ddpg", "td3", "sac")
"""Stable-Baselines3 agents (rl-baselines3-zoo settings), where the task has an environment."""
DEFAULT_METHODS = METHODS[:8]
"""What ``--methods all`` runs (the combination and SB3 rows are asked for by name)."""


@dataclass(frozen=True)
class CNTSettings:
    """CNT's tuning knobs, relative to the task's recipe (its grid: :data:`GRIDS`)."""

    lr_factor: float = 1.0
    """Learning rate, and its schedule's final rate, = the recipe's times this."""
    batch_factor: float = 1.0
    """Batch = the recipe's times this; the budget is in evaluations, so 1/4 the batch is 4x the steps."""
    explore_sigma: float = 0.0
    """Beyond the paper (0: off, the paper): the critic scores each output plus Gaussian noise of
    this std, output units (``CollaborativeTrainer(explore_sigma=...)``); the same evaluations."""


Settings = ESSettings | ReinforceSettings | CNTSettings | None


def _es_grid(pgpe: bool) -> list[Settings]:
    lrs: list[float | None] = [0.005, 0.02] if pgpe else [None]
    return [ESSettings(64, batch, sd, lr) for batch in (32, 256) for sd in (0.01, 0.05) for lr in lrs]


_CNT_GRID: list[Settings] = [CNTSettings(lr, batch) for lr in (1.0, 0.3) for batch in (1.0, 0.25)]

GRIDS: dict[str, list[Settings]] = {
    "cnt": _CNT_GRID,  # 4: learning rate x batch, relative to the task's recipe
    "cnt5": _CNT_GRID,
    "pgpe": _es_grid(True),  # 8: batch x stdev x ClipUp step
    "snes": _es_grid(False),  # 4: batch x stdev (SNES's own learning rates)
    "cem": _es_grid(False),
    "cmaes": _es_grid(False),
    "reinforce": [ReinforceSettings(lr, sd) for lr in (1e-3, 3e-4) for sd in (0.05, 0.3)],
    "cnt_snes": [ESSettings(64, batch, sd) for batch in (32, 256) for sd in (0.002, 0.01)],  # SNES half
}
"""Each method's tuning grid (the oracle: the task's recipe, untuned)."""

_PGPE_PAST_EDGES: list[Settings] = [ESSettings(64, b, sd, lr) for b, sd, lr in (
    (32, 0.01, 0.08), (32, 0.002, 0.02), (32, 0.002, 0.08),
    (4, 0.01, 0.02), (4, 0.01, 0.08), (4, 0.002, 0.02), (4, 0.002, 0.08))]
"""PGPE one step past the edges of its choice (batch 32, stdev 0.01, step 0.02) on the drum and ik."""

EXTENDED: dict[str, dict[str, list[Settings]]] = {  # docs/compare.md: the pendulum's ablation parts 1-2
    "pendulum": {
        "cnt": [CNTSettings(1.0, 4.0), CNTSettings(3.333, 1.0), CNTSettings(3.333, 4.0),
                CNTSettings(1.0, 1.0, 0.3)],  # the last: CNT's exploration noise
        "cnt5": [CNTSettings(1.0, 0.0625), CNTSettings(3.333, 0.25)],
        "reinforce": [ReinforceSettings(1e-3, 1.8), ReinforceSettings(3.333e-3, 0.3),
                      ReinforceSettings(3.333e-3, 1.8)],
        "pgpe": [ESSettings(64, b, sd, lr) for b, sd, lr in (
            (4, 0.01, 0.02), (4, 0.002, 0.02), (4, 0.01, 0.08), (4, 0.002, 0.08),
            (32, 0.002, 0.02), (32, 0.01, 0.08), (32, 0.002, 0.08))],
        "snes": [ESSettings(64, 4, 0.05), ESSettings(64, 32, 0.25)],
        "cem": [ESSettings(64, 2048, 0.05), ESSettings(64, 256, 0.25), ESSettings(64, 2048, 0.25)],
        "cmaes": [ESSettings(64, 4, 0.01), ESSettings(64, 32, 0.002), ESSettings(64, 4, 0.002)],
    },
    "drum": {  # docs/compare.md, the drum's grids extended; CNT also its exploration knob
        "cnt": [CNTSettings(3.333, 0.25), CNTSettings(1.0, 0.0625), CNTSettings(3.333, 0.0625),
                CNTSettings(1.0, 0.25, 2.0), CNTSettings(1.0, 0.25, 3.0)],
        "reinforce": [ReinforceSettings(9e-5, 0.3), ReinforceSettings(3e-4, 1.8),
                      ReinforceSettings(9e-5, 1.8)],
        "cmaes": [ESSettings(64, 4, 0.05), ESSettings(64, 32, 0.25), ESSettings(64, 4, 0.25)],
        "snes": [ESSettings(64, 4, 0.05), ESSettings(64, 32, 0.25), ESSettings(64, 4, 0.25)],
        "cnt_snes": [ESSettings(64, 4, 0.01), ESSettings(64, 32, 0.05), ESSettings(64, 4, 0.05)],
        "cem": [ESSettings(64, 4, 0.05), ESSettings(64, 32, 0.25), ESSettings(64, 4, 0.25)],
        "pgpe": _PGPE_PAST_EDGES,
        "cnt5": [CNTSettings(1.0, 0.0625), CNTSettings(3.333, 0.25), CNTSettings(3.333, 0.0625)],
    },
    # docs/compare.md, exploration noise and a decaying rate: CNT's noise at REINFORCE's stds; on ik
    # also every grid one step past its edges, and REINFORCE's rate decaying by a cosine
    "arm": {"cnt": [CNTSettings(1.0, 1.0, 0.05), CNTSettings(1.0, 1.0, 0.3)]},
    "fk": {"cnt": [CNTSettings(1.0, 0.25, 0.05), CNTSettings(1.0, 0.25, 0.3)]},
    "griewank": {"cnt": [CNTSettings(0.3, 1.0, 0.05), CNTSettings(0.3, 1.0, 0.3)]},
    "ik": {
        "cnt": [CNTSettings(1.0, 1.0, 0.05), CNTSettings(1.0, 1.0, 0.3), CNTSettings(3.333, 1.0, 0.05),
                CNTSettings(1.0, 4.0, 0.05), CNTSettings(3.333, 4.0, 0.05)],
        "cnt5": [CNTSettings(3.333, 1.0), CNTSettings(1.0, 4.0), CNTSettings(3.333, 4.0)],
        "reinforce": [ReinforceSettings(3.333e-3, 0.3), ReinforceSettings(1e-3, 1.8),
                      ReinforceSettings(3.333e-3, 1.8), ReinforceSettings(1e-3, 0.3, lr_final=5e-5)],
        "cem": [ESSettings(64, 4, 0.05), ESSettings(64, 32, 0.25), ESSettings(64, 4, 0.25)],
        "snes": [ESSettings(64, 4, 0.01), ESSettings(64, 32, 0.002), ESSettings(64, 4, 0.002)],
        "cmaes": [ESSettings(64, 4, 0.01), ESSettings(64, 32, 0.002), ESSettings(64, 4, 0.002)],
        "pgpe": _PGPE_PAST_EDGES,
    },
}
"""Settings tried on the tuning seed past the edges of :data:`GRIDS` (one grid step further out),
and CNT's exploration noise, per task and method; a default may be one of these where it beat the
grid's choice.  On the pendulum two combinations of the rule were not run, for lack of machine
time (docs/compare.md)."""

_ARM: dict[str, Settings] = {  # chosen by `--tune` on arm (docs/compare.md)
    "pgpe": ESSettings(64, 32, 0.01, 0.02), "snes": ESSettings(64, 32, 0.01), "cem": ESSettings(64, 32, 0.05),
    "cmaes": ESSettings(64, 32, 0.01), "reinforce": ReinforceSettings(1e-3, 0.3),
}
DEFAULTS: dict[str, dict[str, Settings]] = {
    "arm": _ARM,
    # `--tune` on ik chose arm's settings for every method; then EXTENDED moved all but CEM
    "ik": {**_ARM, "cnt": CNTSettings(3.333, 1.0, 0.05), "cnt5": CNTSettings(3.333, 1.0),
           "reinforce": ReinforceSettings(1e-3, 0.3, lr_final=5e-5), "snes": ESSettings(64, 4, 0.01),
           "cmaes": ESSettings(64, 4, 0.01), "pgpe": ESSettings(64, 4, 0.01, 0.08)},
    "drum": {"cnt": CNTSettings(1.0, 0.25), "cnt5": CNTSettings(1.0, 0.25),  # `--tune`, then EXTENDED
             "snes": ESSettings(64, 32, 0.05), "cem": ESSettings(64, 32, 0.05),
             "cmaes": ESSettings(64, 32, 0.05), "reinforce": ReinforceSettings(3e-4, 1.8),
             "pgpe": ESSettings(64, 4, 0.01, 0.08), "cnt_snes": ESSettings(64, 32, 0.01)},
    "fk": {"cnt": CNTSettings(1.0, 0.25), "cnt5": CNTSettings(1.0, 0.25),  # `--tune`: every method run
           "pgpe": ESSettings(64, 32, 0.01, 0.02), "snes": ESSettings(64, 32, 0.01),
           "cem": ESSettings(64, 256, 0.01), "cmaes": ESSettings(64, 32, 0.01),
           "reinforce": ReinforceSettings(3e-4, 0.3)},
    "griewank": {"cnt": CNTSettings(0.3, 1.0, 0.05), "cnt5": CNTSettings(0.3, 1.0),  # `--tune`, CNT EXTENDED
                 "pgpe": ESSettings(64, 32, 0.01, 0.02), "snes": ESSettings(64, 32, 0.01),
                 "cem": ESSettings(64, 256, 0.05), "cmaes": ESSettings(64, 32, 0.01),
                 "reinforce": ReinforceSettings(3e-4, 0.3)},
    "pendulum": {"cnt": CNTSettings(), "snes": ESSettings(64, 32, 0.05),  # `--tune`: every method run but SB3
                 "reinforce": ReinforceSettings(1e-3, 0.3), "cnt_snes": ESSettings(64, 32, 0.002),
                 # these four beat their grid's choice one step past its edges (EXTENDED)
                 "cnt5": CNTSettings(3.333, 0.25), "pgpe": ESSettings(64, 4, 0.002, 0.02),
                 "cem": ESSettings(64, 2048, 0.25), "cmaes": ESSettings(64, 4, 0.01)},
}
"""Tuned settings per task and method (``--tune`` on its tuning seed); missing: :data:`FALLBACK`."""

FALLBACK: dict[str, Settings] = {"pgpe": ESSettings(64, 32, 0.01, 0.005), "snes": ESSettings(64, 32, 0.01),
                                 "cem": ESSettings(64, 32, 0.01), "cmaes": ESSettings(64, 32, 0.01),
                                 "reinforce": ReinforceSettings(), "cnt_snes": ESSettings(64, 32, 0.002),
                                 "cnt": CNTSettings(), "cnt5": CNTSettings()}


def check_method_settings(method: str, setting: Settings) -> None:
    """``ValueError`` unless ``method`` can run ``setting`` (its trainer's own check; the
    combination's: SNES's; CNT: both factors > 0, a finite explore_sigma >= 0)."""
    if isinstance(setting, ESSettings):
        es.check_settings(cast(es.Algorithm, "snes" if method == "cnt_snes" else method), setting)
    elif isinstance(setting, ReinforceSettings):
        reinforce.check_settings(setting)
    elif isinstance(setting, CNTSettings) and not (setting.lr_factor > 0 and setting.batch_factor > 0
                                                   and 0 <= setting.explore_sigma < math.inf):
        raise ValueError(f"CNT settings need lr_factor > 0, batch_factor > 0 and a finite "
                         f"explore_sigma >= 0: {setting}")


def default_settings(task: str, method: str) -> Settings:
    """The setting ``method`` runs with on ``task`` without ``--tune``."""
    return DEFAULTS.get(task, {}).get(method, FALLBACK.get(method))


def cnt_recipe(ct: CompareTask, settings: CNTSettings) -> dict[str, Any]:
    """The task's CNT recipe with ``settings`` applied: ``lr``, ``lr_final``, ``batch_size`` and
    ``explore_sigma``."""
    recipe = dict(ct.recipe)
    recipe["lr"] = float(recipe["lr"]) * settings.lr_factor
    recipe["lr_final"] = float(recipe.get("lr_final", 0.0)) * settings.lr_factor
    recipe["batch_size"] = max(1, round(int(recipe["batch_size"]) * settings.batch_factor))
    recipe["explore_sigma"] = settings.explore_sigma
    return recipe


def settings_record(ct: CompareTask, settings: Settings) -> dict[str, Any]:
    """What a row of ``results.json`` says a method ran with (CNT: the recipe it ended up with)."""
    if isinstance(settings, CNTSettings):
        return {**cnt_recipe(ct, settings), **dataclasses.asdict(settings)}
    return dataclasses.asdict(settings) if settings is not None else dict(ct.recipe)


def train_cnt(ct: CompareTask, n: int, budget: int, seed: int, x_val: Tensor, points: int = 20,
              settings: CNTSettings = CNTSettings()) -> MethodRun:
    """CNT with ``n`` networks and the task's recipe (``settings`` applied) for ``budget // (n *
    batch)`` steps; the curve is the best network's validation error, the result the
    best-validated network."""
    recipe = cnt_recipe(ct, settings)
    batch = int(recipe["batch_size"])
    steps, every = max(1, budget // (n * batch)), max(1, budget // (n * batch) // points)
    extra: dict[str, Any] = dict(recipe)
    if ct.schedule is not None:
        extra["lr_schedule"] = ct.schedule(steps, every, recipe["lr"], recipe["lr_final"])
    if ct.val_score is not None:
        extra["val_score"] = ct.val_score(x_val)
    trainer = ct.task.trainer(n_networks=n, seed=seed, selection="best", quiet=True, **extra)
    tracker = Tracker(lambda net: ct.val_error(net, x_val), budget, points)
    tracker.record(0, ct.scale * -max(trainer.validate(x_val)))

    def on_eval(step: int, scores: list[float], networks: list[nn.Module]) -> bool:
        tracker.record(step * n * batch, ct.scale * -max(scores))
        return False

    res = trainer.fit(ct.task.sample, max_steps=steps, val_inputs=x_val, eval_every=every,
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
    tracker = Tracker(lambda m: ct.val_error(m, x_val), budget, points)
    tracker.measure(0, net)
    schedule, lr_final = ct.recipe.get("lr_schedule", "cosine"), ct.recipe["lr_final"]
    lr_of: Callable[[int], float] = (ct.schedule(steps, max(1, steps // points), lr, lr_final)
                                     if ct.schedule is not None
                                     else lambda step: lr_at(step, steps, lr, schedule, lr_final, 0))  # CNT's
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = lr_of(step)
        x = ct.task.sample(batch, gen)
        loss = -counted(x, net(x).unsqueeze(0)).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if tracker.due(counted.evals):
            tracker.measure(counted.evals, net)
    return tracker.finish(counted.evals, net, {"steps": float(steps)})


def train_cnt_es(ct: CompareTask, budget: int, seed: int, x_val: Tensor, settings: ESSettings,
                 points: int = 20) -> MethodRun:
    """The combination: CNT (N = 3, its setting for the task) for half of ``budget``, then SNES for the rest,
    its search centred on CNT's best-validated network (stdev ``settings.stdev_init``).  The
    curve runs on: the ES half's evaluations and seconds follow CNT's.  The network reported is
    the better-validated of CNT's and the ES half's (the ES half keeps its start if it never
    improves on it)."""
    cnt = default_settings(ct.task.name, "cnt")
    assert isinstance(cnt, CNTSettings)
    first = train_cnt(ct, 3, budget // 2, seed, x_val, max(1, points // 2), cnt)
    start = first.network

    def from_cnt() -> nn.Module:
        return copy.deepcopy(start).train()

    second = train_es("snes", from_cnt, ct.task.sample, ct.task.critic, budget=budget - first.evals,
                      settings=settings, seed=seed, score=lambda net: ct.val_error(net, x_val),
                      points=max(1, points - points // 2))
    curve = list(first.curve) + [(first.evals + e, first.wall_s + w, v) for e, w, v in second.curve]
    best = min(curve, key=lambda p: p[2])
    network = second.network if best in curve[len(first.curve):] else first.network
    info = {"cnt_evals": float(first.evals), "es_generations": second.info["generations"]}
    return MethodRun(network, first.evals + second.evals, first.wall_s + second.wall_s, curve, info)


def train_sb3_row(ct: CompareTask, algo: str, seed: int) -> MethodRun:
    """Stable-Baselines3 ``algo`` with rl-baselines3-zoo's settings (:mod:`cntrain.baselines.sb3`)
    on the task's environment; its cost is *environment steps* (``evals``), not critic
    evaluations, and it has no validation curve; ``test_error`` is its 100 evaluation episodes."""
    if not ct.sb3:
        raise ValueError(f"{algo} needs an environment; {ct.task.name} has none (pendulum has)")
    from .baselines.sb3 import ZOO, sb3_planner, train_sb3
    from .tasks import pendulum

    model, wall = train_sb3(cast(Literal["ddpg", "td3", "sac"], algo), seed=seed)
    returns = pendulum.run_episodes(sb3_planner(model), range(10_000, 10_100), apply=1)[0]
    steps = int(ZOO[algo]["n_timesteps"])
    error = -float(pendulum.summarize(returns)["mean"])
    return MethodRun(nn.Identity(), steps, wall, [], {"env_steps": float(steps)}, test_error=error)


def run_method(ct: CompareTask, method: str, budget: int, seed: int, x_val: Tensor,
               settings: Settings = None, points: int = 20) -> MethodRun:
    """Train ``method`` on ``ct`` for ``budget`` evaluations from seed ``seed``."""
    def score(net: nn.Module) -> float:
        return ct.val_error(net, x_val)

    t = ct.task
    settings = settings if settings is not None else default_settings(t.name, method)
    if method in ("cnt", "cnt5"):
        assert isinstance(settings, CNTSettings)
        return train_cnt(ct, 3 if method == "cnt" else 5, budget, seed, x_val, points, settings)
    if method in SB3:
        return train_sb3_row(ct, method, seed)
    if method == "cnt_snes":
        assert isinstance(settings, ESSettings)
        return train_cnt_es(ct, budget, seed, x_val, settings, points)
    if method == "oracle":
        if not ct.differentiable:
            raise ValueError(f"the oracle needs a differentiable critic; {t.name}'s is not")
        return train_oracle(ct, budget, seed, x_val, points)
    if method in ALGORITHMS:
        assert isinstance(settings, ESSettings)
        return train_es(method, t.make_network, t.sample, t.critic, budget=budget,
                        settings=settings, seed=seed, score=score, points=points)
    if method == "reinforce":
        assert isinstance(settings, ReinforceSettings)
        return train_reinforce(t.make_network, t.sample, t.critic, budget=budget, settings=settings,
                               seed=seed, score=score, points=points)
    raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
