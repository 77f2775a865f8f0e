"""Fused forward/backward of N stacked MLPs, skipping rows with no gradient.

The CNT loss gives the best network of every sample no loss (Eq. 2-3), so about
1/N of each network's rows carry an exactly-zero output gradient.  Autograd
would still push them through every layer's matmuls; this backward drops them:
per network it keeps the rows whose output gradient is non-zero (padded to the
largest count with zero-gradient rows, which contribute nothing) and runs the
whole backward pass on those rows only.  Stacks so small that per-call overhead dominates
(``SMALL_WORK``; the pendulum's 3 x 30 policies) instead run one ``bmm`` per layer and keep
every row.  Results equal autograd's on both paths (tested).

Layers: ``nn.Linear`` (stacked weights ``[N, out, in]``, biases ``[N, out]``)
and element-wise activations whose derivative is a function of their output:
ReLU, LeakyReLU (slope >= 0), Tanh, Sigmoid, Hardtanh, Identity, or any module
with ``elementwise = True`` and a ``grad_from_output(out)`` method.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import torch
from torch import Tensor, nn
from torch.autograd.function import FunctionCtx, once_differentiable

__all__ = ["supports_fused", "fused_mlp"]


def _local_grad(layer: nn.Module, out: Tensor) -> Tensor | float:
    """d layer(pre) / d pre, written in terms of the layer's output ``out``."""
    if isinstance(layer, nn.ReLU):
        return (out > 0).to(out.dtype)
    if isinstance(layer, nn.LeakyReLU):
        return torch.where(out > 0, 1.0, layer.negative_slope).to(out.dtype)
    if isinstance(layer, nn.Tanh):
        return 1.0 - out * out
    if isinstance(layer, nn.Sigmoid):
        return out * (1.0 - out)
    if isinstance(layer, nn.Hardtanh):
        return ((out > layer.min_val) & (out < layer.max_val)).to(out.dtype)
    if isinstance(layer, nn.Identity):
        return 1.0
    grad_from_output = cast(Callable[[Tensor], "Tensor | float"], layer.grad_from_output)
    return grad_from_output(out)


def supports_fused(layer: nn.Module) -> bool:
    """An element-wise layer whose derivative :func:`_local_grad` knows."""
    if any(True for _ in layer.parameters()):
        return False
    if isinstance(layer, nn.LeakyReLU):
        return layer.negative_slope >= 0
    known = (nn.ReLU, nn.Tanh, nn.Sigmoid, nn.Hardtanh, nn.Identity)
    return isinstance(layer, known) or (
        getattr(layer, "elementwise", False) and callable(getattr(layer, "grad_from_output", None))
    )


SMALL_WORK = 1 << 20
"""Below this many multiply-adds per network and layer (rows x in x out, largest layer)
the stack runs as one ``bmm`` per layer and the backward keeps every row: for such small
products the per-call overhead of the per-network ``mm``s and of compacting the live rows
costs more than the arithmetic they save."""


def _bmm(a: Tensor, b: Tensor, bias: Tensor | None = None) -> Tensor:
    """``a @ b (+ bias)`` batched over N in one call: ``[N, m, k] @ [N, k, p] -> [N, m, p]``."""
    return torch.bmm(a, b) if bias is None else torch.baddbmm(bias, a, b)


def _mm(a: Tensor, b: Tensor, bias: Tensor | None = None) -> Tensor:
    """Batched ``a @ b (+ bias)``: ``[N, m, k] @ [N, k, p] -> [N, m, p]``.

    One ``mm`` per network into slices of one output: on CPU this splits each
    product over all threads, where ``bmm`` splits the N products among them
    (N = 3 on 2 threads leaves one idle half the time)."""
    out = torch.empty(a.shape[0], a.shape[1], b.shape[2], dtype=a.dtype, device=a.device)
    for i in range(a.shape[0]):
        if bias is None:
            torch.mm(a[i], b[i], out=out[i])
        else:
            torch.addmm(bias[i], a[i], b[i], out=out[i])
    return out


class _FusedMLP(torch.autograd.Function):
    @staticmethod
    def forward(ctx: FunctionCtx, x: Tensor, layers: tuple[nn.Module, ...], *params: Tensor) -> Tensor:
        # x: [B, in] -> [N, B, out]; params: (w0, b0, w1, b1, ...) with w: [N, out, in], b: [N, out]
        n = params[0].shape[0]
        small = x.shape[0] * max(w.shape[1] * w.shape[2] for w in params[::2]) < SMALL_WORK
        mm = _bmm if small else _mm
        h = x.unsqueeze(0).expand(n, *x.shape)
        saved = [h]  # saved[i] = input of layer i; saved[-1] = the output
        k = 0
        for layer in layers:
            if isinstance(layer, nn.Linear):
                w, b = params[k], params[k + 1]
                if h.shape[-1] == 1:  # an outer product: broadcasting beats a K=1 matmul
                    h = torch.addcmul(b.unsqueeze(1), h, w.transpose(1, 2))
                else:
                    h = mm(h, w.transpose(1, 2), b.unsqueeze(1) if small else b)
                k += 2
            else:
                h = layer(h)
            saved.append(h)
        ctx.layers = layers  # type: ignore[attr-defined]
        ctx.x_shape = x.shape  # type: ignore[attr-defined]
        ctx.small = small  # type: ignore[attr-defined]
        ctx.save_for_backward(*saved, *params)
        return h

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_y: Tensor) -> tuple[Tensor | None, ...]:
        layers: tuple[nn.Module, ...] = ctx.layers
        saved = ctx.saved_tensors[: len(layers) + 1]
        params = ctx.saved_tensors[len(layers) + 1 :]
        n, b = grad_y.shape[:2]
        g = grad_y
        small: bool = ctx.small
        mm = _bmm if small else _mm
        idx: Tensor | None = None
        flat: Tensor | None = None
        live = None if small else (g != 0).flatten(2).any(-1)  # [N, B]
        c = b if live is None else int(live.sum(dim=1).max())
        if live is not None and c < b:  # keep each network's live rows first (stable), pad with dead ones
            idx = torch.sort((~live).to(torch.uint8), dim=1, stable=True).indices[:, :c]  # [N, C]
            first = torch.arange(n, device=idx.device).unsqueeze(1) * b
            flat = (idx + first).reshape(-1)  # rows of [N*B, ...]

        def rows(t: Tensor) -> Tensor:
            """[N, B, k] -> [N, C, k]: the kept rows of every network."""
            if idx is None or flat is None:
                return t
            if t.stride(0) == 0:  # the shared input, expanded over N
                return t[0].index_select(0, idx.reshape(-1)).view(n, c, -1)
            return t.reshape(n * b, -1).index_select(0, flat).view(n, c, -1)

        g = rows(g.contiguous())

        grads: list[Tensor | None] = [None] * len(params)
        k = len(params)
        first_linear = next(i for i, m in enumerate(layers) if isinstance(m, nn.Linear))
        for i in range(len(layers) - 1, -1, -1):
            layer = layers[i]
            if isinstance(layer, nn.Linear):
                k -= 2
                w = params[k]
                grads[k] = mm(g.transpose(1, 2), rows(saved[i]))  # [N, out, in]
                grads[k + 1] = g.sum(dim=1)  # [N, out]
                if i > first_linear or ctx.needs_input_grad[0]:
                    g = mm(g, w)  # [N, C, in]
                else:
                    break  # nothing below needs a gradient
            elif isinstance(layer, nn.ReLU):
                g = torch.ops.aten.threshold_backward(g, rows(saved[i + 1]), 0.0)
            else:
                g = g * _local_grad(layer, rows(saved[i + 1]))
        grad_x = None
        if ctx.needs_input_grad[0]:
            if idx is not None:
                g = torch.zeros(n, b, g.shape[-1], dtype=g.dtype, device=g.device).scatter_(
                    1, idx.unsqueeze(-1).expand_as(g), g)
            grad_x = g.sum(dim=0).reshape(ctx.x_shape)
        return (grad_x, None, *grads)


def fused_mlp(x: Tensor, layers: tuple[nn.Module, ...], params: list[Tensor]) -> Tensor:
    """Run N stacked MLPs: ``x: [B, in] -> [N, B, out]`` (``params`` in layer order)."""
    if params and x.shape[-1] != params[0].shape[-1]:  # broadcasting would hide a wrong width
        raise RuntimeError(f"inputs have {x.shape[-1]} features, the first Linear layer takes "
                           f"{params[0].shape[-1]}")
    out: Tensor = _FusedMLP.apply(x, layers, *params)
    return out
