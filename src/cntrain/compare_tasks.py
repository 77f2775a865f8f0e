"""The tasks of ``cntrain compare``: each one's :class:`~cntrain.tasks.base.Task`, CNT recipe,
budget in steps, error metric and whether its critic is differentiable (the oracle).

Inside ``compare`` every method minimises an *error*, lower is better.  Where the critic is
minus an error (arm, griewank, ik, fk) the validation error of a network is ``scale * -mean
critic`` (:func:`cntrain.compare_core.val_error`) and the test error the task's own
``evaluate(net)["mean"]``.  The pendulum's metric is a return (higher is better): its error is
minus the return of closed-loop episodes (validation: simulated from reset-like starts; test:
gymnasium's 100 evaluation episodes), and the report shows the return again.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from .compare_core import val_error
from .nets import mlp
from .tasks.base import Task

__all__ = ["ARM_LINKS", "TASKS", "CompareTask", "arm_task", "build"]

ARM_LINKS = (1.0, 0.7)
"""Link lengths of the README's own-task example (examples/planar_arm.py)."""


@dataclass(frozen=True)
class CompareTask:
    """A task as ``cntrain compare`` runs it."""

    task: Task
    metric: str
    """What the error is (table header)."""
    recipe: dict[str, Any]
    """CNT's trainer settings: lr, batch_size, lr_schedule, lr_final."""
    steps: dict[str, int]
    """CNT (N = 3) steps per budget; the budget in evaluations is ``3 * batch_size * steps``."""
    differentiable: bool
    """Whether the critic can be differentiated (the oracle row)."""
    scale: float = 1.0
    """Validation error = ``scale * -mean critic`` (metres -> cm for ik)."""
    higher_is_better: bool = False
    """The metric is a score (a return): the error is minus it, the report shows the score."""
    val_set: Callable[[int, int], Tensor] | None = None
    """``(n, seed) -> x_val``: the validation inputs (None: ``task.inputs``, the sampler's)."""
    val_score: Callable[[Tensor], Callable[[list[nn.Module]], list[float]]] | None = None
    """``x_val -> (networks -> scores)``, higher is better: the validation of every method (CNT's
    trainer keeps its networks by it); None: the critic's mean on ``x_val``."""
    schedule: Callable[[int, int, float, float], Any] | None = None
    """``(steps, eval_every, lr, lr_final) -> lr_schedule`` of CNT's trainer where the recipe's
    depends on the steps."""
    test_key: str = "mean"
    """The key of ``task.evaluate(net)`` that is the test metric."""
    sb3: bool = False
    """Whether Stable-Baselines3's DDPG/TD3/SAC run on this task's environment (pendulum)."""
    notes: list[str] = field(default_factory=list)

    def budget(self, name: str) -> int:
        """Critic evaluations of budget ``name``."""
        return 3 * int(self.recipe["batch_size"]) * self.steps[name]

    def validation_inputs(self, n: int, seed: int) -> Tensor:
        """The validation inputs ``[n, in]`` of one training seed (:attr:`val_set` or the sampler)."""
        return self.val_set(n, seed) if self.val_set is not None else self.task.inputs(n, seed)

    def val_error(self, net: nn.Module, x_val: Tensor) -> float:
        """Validation error of one network, lower is better (:attr:`val_score` or the critic)."""
        if self.val_score is not None:
            return self.scale * -float(self.val_score(x_val)([net])[0])
        return val_error(self.task.critic, net, x_val, self.scale)

    def test_error(self, net: nn.Module) -> float:
        """The task's test metric of one network (its own test set), as an error (lower is better)."""
        assert self.task.evaluate is not None
        value = float(self.task.evaluate(net)[self.test_key])
        return -value if self.higher_is_better else value


def _arm_fk(q: Tensor) -> Tensor:
    """Hand position ``[..., 2]`` of the 2-link planar arm at joint angles ``q: [..., 2]``."""
    a, b = q[..., 0], q[..., 0] + q[..., 1]
    l1, l2 = ARM_LINKS
    hand: Tensor = torch.stack([l1 * torch.cos(a) + l2 * torch.cos(b),
                                l1 * torch.sin(a) + l2 * torch.sin(b)], dim=-1)
    return hand


def _arm_sample(batch_size: int, generator: torch.Generator) -> Tensor:
    return _arm_fk(torch.rand(batch_size, 2, generator=generator) * torch.pi)


def _arm_critic(x: Tensor, y: Tensor) -> Tensor:
    scores: Tensor = -(_arm_fk(y) - x).norm(dim=-1)
    return scores


def arm_task(n_test: int = 10_000, test_seed: int = 2019) -> Task:
    """The README's own-task example (examples/planar_arm.py): reach targets ``[B, 2]`` of a 2-link
    planar arm (links 1 and 0.7) with ``mlp(2, [64, 64], 2)``; critic minus the reach error;
    ``evaluate``: mean/std reach error over ``n_test`` test targets."""
    x_test = _arm_sample(n_test, torch.Generator().manual_seed(test_seed))

    def evaluate(net: nn.Module) -> dict[str, float]:
        with torch.no_grad():
            err = (_arm_fk(net(x_test)) - x_test).norm(dim=-1)
        return {"mean": float(err.mean()), "std": float(err.std())}

    return Task("arm", sample=_arm_sample, critic=_arm_critic, make_network=lambda: mlp(2, [64, 64], 2),
                evaluate=evaluate)


def _arm() -> CompareTask:
    return CompareTask(arm_task(), "mean reach error (arm length 1.7)",
                       {"lr": 1e-3, "batch_size": 256, "lr_schedule": "constant", "lr_final": 0.0},
                       {"quick": 3000, "paper": 10_000}, differentiable=True)


def _griewank() -> CompareTask:
    from .tasks import griewank

    return CompareTask(griewank.task(), "mean absolute error",
                       {"lr": 1e-3, "batch_size": 256, "lr_schedule": "constant", "lr_final": 0.0},
                       {"quick": 4000, "paper": 200_000}, differentiable=True)


def _chain() -> Any:
    from .tasks.kinematics import load_chain

    return load_chain(None, None)


def _ik() -> CompareTask:
    from .tasks.ik import ik_task

    return CompareTask(ik_task(_chain()), "mean reach error (cm)",
                       {"lr": 1e-3, "batch_size": 256, "lr_schedule": "cosine", "lr_final": 5e-5},
                       {"quick": 1000, "paper": 200_000}, differentiable=True, scale=100.0)


def _fk() -> CompareTask:
    from .tasks.ik import fk_task

    return CompareTask(fk_task(_chain()), "mean distance (cm)",
                       {"lr": 1e-3, "batch_size": 256, "lr_schedule": "constant", "lr_final": 0.0},
                       {"quick": 3000, "paper": 200_000}, differentiable=True, scale=100.0)


def _pendulum() -> CompareTask:
    from .tasks import pendulum

    def starts(n: int, seed: int) -> Tensor:  # reset-like states, as the pendulum experiment validates
        return pendulum.reset_states(n, torch.Generator().manual_seed(seed))

    def schedule(steps: int, every: int, lr: float, lr_final: float) -> Any:
        return pendulum.chunked_cosine(lr, lr_final, every, steps)

    return CompareTask(pendulum.task(), "100-episode mean return (Pendulum-v1)",
                       {"lr": 1e-3, "batch_size": 256, "lr_final": 5e-5},
                       {"quick": 40_000, "paper": 60_000}, differentiable=True, higher_is_better=True,
                       val_set=starts, val_score=lambda x0: pendulum.episode_val_score(x0, 5),
                       schedule=schedule, sb3=True,
                       notes=["paper design: 3 x 30 ReLU, 25 planned torques, 5 applied, 25-step critic"])


DRUM_VAL_RHYTHMS = 16
"""Strict validation of the drum in ``compare``: this many random rhythms and as many metric
patterns (the drum experiment's seed-0 validation set), the same for every method and seed."""


def _drum() -> CompareTask:
    from .experiments.drum import strict_val_score, validation_rhythms
    from .tasks import drum

    score: list[Callable[[list[nn.Module]], list[float]]] = []  # built once: every validation plays it

    def strict(x_val: Tensor) -> Callable[[list[nn.Module]], list[float]]:
        del x_val  # the networks play validation rhythms closed loop; no windows are scored
        if not score:
            score.append(strict_val_score(validation_rhythms(DRUM_VAL_RHYTHMS, 0)))
        return score[0]

    return CompareTask(drum.task(), "strict 10 ms cosine similarity, simulation (Table 6)",
                       {"lr": 3e-3, "batch_size": 128, "lr_schedule": "cosine", "lr_final": 1.5e-4,
                        "backend": "loop"},
                       {"quick": 5000, "paper": 30_000}, differentiable=False, higher_is_better=True,
                       test_key="sim", val_score=strict,
                       notes=["validation, for every method: the strict 10 ms cosine of closed-loop play "
                              f"on {DRUM_VAL_RHYTHMS} + {DRUM_VAL_RHYTHMS} validation rhythms (the drum "
                              "experiment's); training windows fixed (not its staged replay)"])


TASKS: dict[str, Callable[[], CompareTask]] = {"arm": _arm, "griewank": _griewank, "ik": _ik, "fk": _fk,
                                                "pendulum": _pendulum, "drum": _drum}
"""Task name -> builder."""


def build(name: str) -> CompareTask:
    """The compare task ``name`` (``ValueError`` for an unknown one)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}")
    return TASKS[name]()
