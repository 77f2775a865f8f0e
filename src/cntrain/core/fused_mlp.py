"""Fused forward/backward of N stacked MLPs, skipping rows with no gradient.

The CNT loss gives the best network of every sample no loss (Eq. 2-3), so about
1/N of each network's rows carry an exactly-zero output gradient.  Autograd
would still push them through every layer's matmuls; this backward drops them:
per network it keeps the rows whose output gradient is non-zero (padded to the
largest count with zero-gradient rows, which contribute nothing) and runs the
whole backward pass on those rows only.  Results equal autograd's (tested).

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


def _low_linears(layers: tuple[nn.Module, ...], low: torch.dtype | None) -> list[torch.dtype | None]:
    """Per ``nn.Linear`` in order: the dtype its matmuls run in (None = the input's).

    With ``low`` set, the hidden-to-hidden layers use it; the first layer (which sees
    the raw inputs) and the last (which writes the outputs) stay in full precision,
    so neither the inputs nor the outputs are rounded to ``low``'s few mantissa bits."""
    n_lin = sum(isinstance(m, nn.Linear) for m in layers)
    return [low if low is not None and 0 < j < n_lin - 1 else None for j in range(n_lin)]


class _FusedMLP(torch.autograd.Function):
    @staticmethod
    def forward(ctx: FunctionCtx, x: Tensor, layers: tuple[nn.Module, ...], low: torch.dtype | None,
                *params: Tensor) -> Tensor:
        # x: [B, in] -> [N, B, out]; params: (w0, b0, w1, b1, ...) with w: [N, out, in], b: [N, out]
        n = params[0].shape[0]
        dtypes = _low_linears(layers, low)
        h = x.unsqueeze(0).expand(n, *x.shape)
        saved = [h]  # saved[i] = input of layer i; saved[-1] = the output
        weights: list[Tensor] = []  # each Linear's weight in the dtype its matmuls use
        k = 0
        for layer in layers:
            if isinstance(layer, nn.Linear):
                w, b = params[k], params[k + 1]
                dt = dtypes[k // 2] or w.dtype
                w, b = w.to(dt), b.to(dt)
                if h.dtype != dt:  # the stored input is the one the matmul used
                    h = h.to(dt)
                    saved[-1] = h
                weights.append(w)
                if h.shape[-1] == 1:  # an outer product: broadcasting beats a K=1 matmul
                    h = torch.addcmul(b.unsqueeze(1), h, w.transpose(1, 2))
                else:
                    h = _mm(h, w.transpose(1, 2), b)
                k += 2
            else:
                h = layer(h)
            saved.append(h)
        ctx.layers = layers  # type: ignore[attr-defined]
        ctx.x_shape, ctx.x_dtype = x.shape, x.dtype  # type: ignore[attr-defined]
        ctx.n_saved = len(saved)  # type: ignore[attr-defined]
        ctx.save_for_backward(*saved, *weights, *params[1::2])
        return h

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_y: Tensor) -> tuple[Tensor | None, ...]:
        layers: tuple[nn.Module, ...] = ctx.layers
        saved = ctx.saved_tensors[: ctx.n_saved]
        n_lin = (len(ctx.saved_tensors) - ctx.n_saved) // 2
        weights = ctx.saved_tensors[ctx.n_saved : ctx.n_saved + n_lin]
        biases = ctx.saved_tensors[ctx.n_saved + n_lin :]
        n, b = grad_y.shape[:2]
        g = grad_y
        live = (g != 0).flatten(2).any(-1)  # [N, B]
        c = int(live.sum(dim=1).max())
        if any(w.dtype != grad_y.dtype for w in weights):
            # oneDNN's low-precision matmuls build a kernel per shape (milliseconds each):
            # round the kept rows up to a multiple of 32 so that a few shapes recur
            c = min(b, -(-c // 32) * 32)
        idx: Tensor | None = None
        flat: Tensor | None = None
        if c < b:  # keep each network's live rows first (stable), pad with dead ones
            idx = torch.sort((~live).to(torch.uint8), dim=1, stable=True).indices[:, :c]  # [N, C]
            flat = (idx + torch.arange(n).unsqueeze(1) * b).reshape(-1)  # rows of [N*B, ...]

        def rows(t: Tensor) -> Tensor:
            """[N, B, k] -> [N, C, k]: the kept rows of every network."""
            if idx is None or flat is None:
                return t
            if t.stride(0) == 0:  # the shared input, expanded over N
                return t[0].index_select(0, idx.reshape(-1)).view(n, c, -1)
            return t.reshape(n * b, -1).index_select(0, flat).view(n, c, -1)

        g = rows(g.contiguous())

        grads: list[Tensor | None] = [None] * (2 * n_lin)
        j = n_lin
        first_linear = next(i for i, m in enumerate(layers) if isinstance(m, nn.Linear))
        for i in range(len(layers) - 1, -1, -1):
            layer = layers[i]
            if isinstance(layer, nn.Linear):
                j -= 1
                w, bias = weights[j], biases[j]
                g = g.to(w.dtype)
                grads[2 * j] = _mm(g.transpose(1, 2), rows(saved[i])).to(bias.dtype)  # [N, out, in]
                grads[2 * j + 1] = g.sum(dim=1, dtype=bias.dtype)  # [N, out]
                if i > first_linear or ctx.needs_input_grad[0]:
                    g = _mm(g, w)  # [N, C, in]
                else:
                    break  # nothing below needs a gradient
            elif isinstance(layer, nn.ReLU):
                g = torch.ops.aten.threshold_backward(g, rows(saved[i + 1]), 0.0)
            else:
                g = g * _local_grad(layer, rows(saved[i + 1]))
        grad_x = None
        if ctx.needs_input_grad[0]:
            g = g.to(ctx.x_dtype)
            if idx is not None:
                g = torch.zeros(n, b, g.shape[-1], dtype=g.dtype).scatter_(
                    1, idx.unsqueeze(-1).expand_as(g), g)
            grad_x = g.sum(dim=0).reshape(ctx.x_shape)
        return (grad_x, None, None, *grads)


def fused_mlp(x: Tensor, layers: tuple[nn.Module, ...], params: list[Tensor],
              low: torch.dtype | None = None) -> Tensor:
    """Run N stacked MLPs: ``x: [B, in] -> [N, B, out]`` (``params`` in layer order).

    ``low`` (e.g. ``torch.bfloat16``): dtype of the hidden-to-hidden matmuls, forward
    and backward (see :func:`_low_linears`); parameters and their gradients stay in
    their own dtype."""
    out: Tensor = _FusedMLP.apply(x, layers, low, *params)
    return out
