"""The 1-D Griewank function (paper Section 4.1, Eq. 4, Table 1).

``f(x) = 1 + x^2 / 4000 - cos(x)`` on ``x ~ U[-600, 600]``, about 191 periods
of the cosine ripple over the domain.  The CNT critic is the negative absolute
error ``-|f(x) - g(x)|`` (higher is better); supervised phi gets the labels f(x).

Networks take raw x and return raw f: input and output scaling are fixed
:class:`~cntrain.nets.Affine` layers inside the network, identical for phi and CNT.
:func:`task` bundles it all as a :class:`~cntrain.tasks.base.Task`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ..nets import Affine, mlp
from .base import Task

__all__ = ["LOW", "HIGH", "PAPER", "griewank", "sample", "critic", "make_network", "test_inputs",
           "abs_errors", "summarize", "mean_abs_ripple", "task"]

LOW, HIGH = -600.0, 600.0

# Table 1 of the paper: mean absolute error and its standard deviation.
PAPER = {
    "phi": {"mean": 0.125, "std": 0.022},
    "theta1": {"mean": 0.127, "std": 0.026},
    "theta2": {"mean": 0.131, "std": 0.018},
    "theta3": {"mean": 0.125, "std": 0.018},
}


def griewank(x: Tensor) -> Tensor:
    """Eq. 4, element-wise."""
    return 1.0 + x * x / 4000.0 - torch.cos(x)


def sample(batch_size: int, generator: torch.Generator) -> Tensor:
    """Training inputs ``[B, 1]`` uniform on [-600, 600]."""
    return torch.rand(batch_size, 1, generator=generator) * (HIGH - LOW) + LOW


def critic(x: Tensor, y: Tensor) -> Tensor:
    """``x: [B, 1]``, ``y: [N, B, 1]`` -> ``-|f(x) - y|: [N, B]``."""
    return -(griewank(x).unsqueeze(0) - y).abs().squeeze(-1)


def make_network(hidden: Sequence[int] = (200, 200, 200), input_scale: float = 1.0 / 600.0,
                 output_scale: float = 1.0, output_shift: float = 0.0) -> nn.Sequential:
    """``Affine(input_scale) -> ReLU MLP -> Affine(output_scale, output_shift)`` (paper: 3 x 200 ReLU)."""
    return nn.Sequential(Affine(input_scale), *mlp(1, hidden, 1), Affine(output_scale, output_shift))


def test_inputs(n: int = 10_000, seed: int = 2019) -> Tensor:
    """Fixed test inputs ``[n, 1]`` (their own seed, apart from training)."""
    return sample(n, torch.Generator().manual_seed(seed))


@torch.no_grad()
def abs_errors(net: nn.Module, x: Tensor) -> Tensor:
    """``|f(x) - net(x)|: [n]`` for a single network ``x: [n, 1] -> [n, 1]``."""
    errors: Tensor = (griewank(x) - net(x)).abs().squeeze(-1)
    return errors


def summarize(errors: Tensor) -> dict[str, float]:
    """Table 1's row of one network from its errors: mean and std, plus median and max."""
    return {"mean": float(errors.mean()), "std": float(errors.std()),
            "median": float(errors.median()), "max": float(errors.max())}


def mean_abs_ripple() -> float:
    """MAE of a model that gets the x^2 trend exactly but not the ripple: E|cos x| = 2/pi."""
    return 2.0 / math.pi


def task(hidden: Sequence[int] = (200, 200, 200), input_scale: float = 1.0 / 600.0,
         n_test: int = 10_000, test_seed: int = 2019) -> Task:
    """The Griewank task (Table 1): networks ``make_network(hidden, input_scale)``; ``evaluate``
    gives one network's :func:`summarize` row over ``n_test`` test inputs drawn with their own
    seed ``test_seed`` (paper: 10,000)."""
    x_test = test_inputs(n_test, test_seed)

    def evaluate(net: nn.Module) -> dict[str, float]:
        return summarize(abs_errors(net, x_test))

    return Task("griewank", sample=sample, critic=critic,
                make_network=lambda: make_network(hidden, input_scale), evaluate=evaluate, paper=PAPER)
