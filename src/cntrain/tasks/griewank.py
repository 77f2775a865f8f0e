"""The 1-D Griewank function (paper Section 4.1, Eq. 4, Table 1).

``f(x) = 1 + x^2 / 4000 - cos(x)`` on ``x ~ U[-600, 600]``, about 191 periods
of the cosine ripple over the domain.  The CNT critic is the negative absolute
error ``-|f(x) - g(x)|`` (higher is better); supervised phi gets the labels f(x).

Networks take raw x and return raw f: input and output scaling are fixed
:class:`~cntrain.nets.Affine` layers inside the network, identical for phi and CNT.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ..nets import Affine, mlp

__all__ = ["LOW", "HIGH", "griewank", "sample", "critic", "make_network", "test_inputs", "abs_errors"]

LOW, HIGH = -600.0, 600.0


def griewank(x: Tensor) -> Tensor:
    """Eq. 4, element-wise."""
    return 1.0 + x * x / 4000.0 - torch.cos(x)


def sample(batch_size: int, generator: torch.Generator) -> Tensor:
    """Training inputs ``[B, 1]`` uniform on [-600, 600]."""
    return torch.rand(batch_size, 1, generator=generator) * (HIGH - LOW) + LOW


def critic(x: Tensor, y: Tensor) -> Tensor:
    """``x: [B, 1]``, ``y: [N, B, 1]`` -> ``-|f(x) - y|: [N, B]``."""
    return -(griewank(x).unsqueeze(0) - y).abs().squeeze(-1)


def make_network(
    hidden: Sequence[int] = (200, 200, 200), input_scale: float = 1.0 / 600.0,
    output_scale: float = 1.0, output_shift: float = 0.0, spread_init: bool = False,
    spread_slope: float | None = None,
) -> nn.Sequential:
    """``Affine(input_scale) -> ReLU MLP -> Affine(output_scale, output_shift)``.

    ``spread_init`` re-draws the first layer so its ReLU breakpoints ``-b/w`` are
    uniform over the (scaled) input range instead of clustered near 0 (default
    ``nn.Linear`` init).  The weights keep their default magnitude, or all get
    magnitude ``spread_slope`` (steep hinges; random signs) when it is given.
    """
    net = mlp(1, hidden, 1)
    if spread_init:
        first = net[0]
        assert isinstance(first, nn.Linear)
        with torch.no_grad():
            half = (HIGH - LOW) / 2 * abs(input_scale)
            w = first.weight  # [h, 1]
            magnitude = w.abs().clamp_min(0.1) if spread_slope is None else torch.full_like(w, spread_slope)
            w.copy_(torch.sign(w) * magnitude)
            knots = (torch.rand(w.shape[0]) * 2 - 1) * half
            first.bias.copy_(-w.squeeze(1) * knots)
    return nn.Sequential(Affine(input_scale), *net, Affine(output_scale, output_shift))


def test_inputs(n: int = 10_000, seed: int = 2019) -> Tensor:
    """Fixed test inputs ``[n, 1]`` (their own seed, apart from training)."""
    return sample(n, torch.Generator().manual_seed(seed))


@torch.no_grad()
def abs_errors(net: nn.Module, x: Tensor) -> Tensor:
    """``|f(x) - net(x)|: [n]`` for a single network ``x: [n, 1] -> [n, 1]``."""
    errors: Tensor = (griewank(x) - net(x)).abs().squeeze(-1)
    return errors


def mean_abs_ripple() -> float:
    """MAE of a model that gets the x^2 trend exactly but not the ripple: E|cos x| = 2/pi."""
    return 2.0 / math.pi
