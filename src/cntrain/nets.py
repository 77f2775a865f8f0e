"""Network builders shared by tasks, baselines and examples."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = ["Affine", "mlp"]


def mlp(
    in_features: int, hidden: Sequence[int], out_features: int, out_activation: nn.Module | None = None
) -> nn.Sequential:
    """Feed-forward ReLU network ``in -> hidden... -> out`` (the paper's architecture:
    ``hidden=(200, 200, 200)`` for Griewank and FK).  A plain ``nn.Sequential`` of
    ``Linear``/``ReLU``, so stacked ensembles take the fused batched-matmul path."""
    if in_features < 1 or out_features < 1 or any(h < 1 for h in hidden):
        raise ValueError(f"layer sizes must be >= 1, got in={in_features}, hidden={list(hidden)}, "
                         f"out={out_features}")
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, out_features))
    if out_activation is not None:
        layers.append(out_activation)
    return nn.Sequential(*layers)


class Affine(nn.Module):
    """Fixed element-wise ``x * scale + shift`` (no parameters): input and output
    scaling inside a network, so the network maps raw inputs to raw outputs and a
    saved network needs no separate pre/post-processing.  ``scale``/``shift`` are
    numbers or per-feature sequences (last dimension), e.g. joint limits
    ``mid + half_range * tanh(h)`` for IK outputs."""

    elementwise = True  # lets stacked ensembles keep the fused path

    def __init__(self, scale: float | Sequence[float], shift: float | Sequence[float] = 0.0) -> None:
        super().__init__()
        self.scale: float | tuple[float, ...] = (
            float(scale) if isinstance(scale, (int, float)) else tuple(float(v) for v in scale))
        self.shift: float | tuple[float, ...] = (
            float(shift) if isinstance(shift, (int, float)) else tuple(float(v) for v in shift))

    def _as(self, v: float | tuple[float, ...], like: Tensor) -> Tensor | float:
        return v if isinstance(v, float) else torch.tensor(v, dtype=like.dtype, device=like.device)

    def forward(self, x: Tensor) -> Tensor:
        """``x * scale + shift``, element-wise over the last dimension."""
        return x * self._as(self.scale, x) + self._as(self.shift, x)

    def grad_from_output(self, out: Tensor) -> Tensor | float:
        """Derivative w.r.t. the input (used by the fused backward)."""
        return self._as(self.scale, out)

    def extra_repr(self) -> str:
        """``scale=..., shift=...`` in the module's printout."""
        return f"scale={self.scale}, shift={self.shift}"
