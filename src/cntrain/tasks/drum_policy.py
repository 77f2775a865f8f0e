"""The drum task's network (paper Section 4.4): its input layout and the policy.

Input ``x: [B, 32]`` = ``(phi / phi_max, omega / command_scale, 20 target bins of the 200 ms
window, 10 bins of the next 100 ms)`` (:func:`window_inputs`); output ``y: [B, 40]`` motor
velocity commands in rad/s, 5 ms each.  The architecture is ours (the paper does not give
one): a small time-convolutional network (:class:`ConvPolicy`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import cast

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from .drum_plant import DrumConfig, StickState

__all__ = ["Policy", "window_inputs", "ConvPolicy", "make_network"]

Policy = Callable[[Tensor], Tensor]  # x: [B, n_inputs] -> commands [B, n_commands]


def window_inputs(state: StickState, bins: Tensor, cfg: DrumConfig) -> Tensor:
    """Network input ``[B, 32]`` from the state and ``bins: [B, 30]`` (0/1: window + look-ahead)."""
    head = torch.stack([state.phi / cfg.phi_max, state.omega / cfg.command_scale], dim=-1)
    return torch.cat([head, bins.to(head.dtype)], dim=-1)


class ConvPolicy(nn.Module):
    """Time-convolutional policy: the 30 target bins as a sequence, beside the state
    (``phi``, ``omega``, and both times a decay over the bins); same-padded convolutions of
    ``kernel`` bins (``channels`` wide) give ``bin_ms / hold_ms`` commands per bin, of which
    the first 40 are kept: ``x: [B, 32] -> [B, 40]``, bounded by ``headroom * command_scale
    * tanh`` (``headroom > 1``: past the plant's limit, which clips; see :func:`make_network`).
    Weights are shared over time, so "strike so many ms before a target" is learnt once.

    Only the positions the kept commands depend on are computed (the last layers need
    fewer of the 30 bins than the first): the same function as running every same-padded
    convolution over all 30 bins and cropping at the end, at about 3/4 of the cost."""

    def __init__(self, cfg: DrumConfig, channels: Sequence[int] = (48, 48), kernel: int = 9,
                 headroom: float = 1.0) -> None:
        super().__init__()
        if headroom < 1.0:
            raise ValueError(f"headroom must be >= 1 (outputs reach the plant's limit), got {headroom}")
        if kernel % 2 != 1:
            raise ValueError(f"kernel must be odd (same padding), got {kernel}")
        self.cfg, self.scale = cfg, headroom * cfg.command_scale
        layers: list[nn.Module] = []
        width = 5
        for c in channels:
            layers += [nn.Conv1d(width, c, kernel, padding=kernel // 2), nn.ReLU()]
            width = c
        self.per_bin = cfg.bin_ms // cfg.hold_ms
        layers.append(nn.Conv1d(width, self.per_bin, 1))
        self.body = nn.Sequential(*layers)
        n = cfg.n_bins + cfg.n_lookahead_bins
        self.register_buffer("decay", torch.exp(-torch.arange(n, dtype=torch.float32) / 4.0))
        self.needs = self._needed_positions(-(-cfg.n_commands // self.per_bin))

    def _needed_positions(self, n_out: int) -> list[int]:
        """Per layer of ``body``, how many leading output positions are needed so that the
        last layer's first ``n_out`` are exact (a same-padded kernel of half-width h needs
        h more positions of its input than of its output)."""
        needs: list[int] = []
        need = n_out
        for layer in reversed(self.body):
            needs.append(need)
            if isinstance(layer, nn.Conv1d):
                need += layer.kernel_size[0] // 2
        return needs[::-1]

    def forward(self, x: Tensor) -> Tensor:
        bins = x[..., 2:]  # [B, 30]
        phi, omega = x[..., :1].expand_as(bins), x[..., 1:2].expand_as(bins)
        decay = cast(Tensor, self.decay).expand_as(bins)
        h = torch.stack([bins, phi, omega, phi * decay, omega * decay], dim=-2)  # [B, 5, 30]
        for layer, need in zip(self.body, self.needs, strict=True):
            if isinstance(layer, nn.Conv1d):  # same padding on the left, crop on the right
                half = layer.kernel_size[0] // 2
                h = h[..., : need + half]
                h = F.pad(h, (half, need + half - h.shape[-1]))
                h = F.conv1d(h, layer.weight, layer.bias)  # [B, C, need]
            else:
                h = layer(h)
        out = h.float().transpose(-1, -2).flatten(-2)[..., : self.cfg.n_commands]  # [B, 40]
        return self.scale * torch.tanh(out)


def make_network(cfg: DrumConfig, hidden: Sequence[int] = (48, 48), headroom: float = 1.0,
                 kernel: int = 9) -> nn.Module:
    """A fresh :class:`ConvPolicy` with ``hidden`` channels and ``kernel``-bin kernels.

    ``headroom = 1`` (the default, the paper's design) bounds the outputs exactly at the
    plant's nominal limit.  With ``headroom > 1`` (beyond the paper) the plant's clipping
    does the last part of the bounding, so a full-speed command is no longer a saturated
    ``tanh`` (Eq. 1-3 then still move it)."""
    return ConvPolicy(cfg, hidden, kernel, headroom)
