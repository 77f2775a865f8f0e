"""EvoTorch's per-generation tensor work, done in column blocks that stay in cache: the same
operations in the same order, so the same bits as EvoTorch's own at the same thread count (tested
in ``tests/baselines/test_es_blocked.py`` at 1, 2 and 4 threads; PGPE's against cntrain's
contiguous pair sampler, below), and on ik's network 0.6x (SNES) and 0.75x (CMA-ES) of the time a
generation (``cntrain bench es``).

A generation of SNES, separable CMA-ES or PGPE on ik's network (popsize 64, 82,607 parameters)
makes and reads several ``[64, 82607]`` temporaries, ~21 MB each, one full pass per elementwise
operation.  Every one of those operations is per column (per parameter), and the reductions are
over the population (dim 0), so the same operations over ``BLOCK`` columns at a time give the
same values while their temporaries fit in the core's cache.  ``normal_`` and the population's
forward are left as they are: they draw the random numbers and they are not elementwise.

Written against EvoTorch 0.6.1 (``constraints.txt``): these classes override its
``_fill``/``_compute_gradients`` (SNES, PGPE) and ``sample_distribution``/``update_m``/``update_C``
(separable CMA-ES).  Needs ``pip install 'cntrain[peers]'``; import it only from
:mod:`cntrain.baselines.es` once EvoTorch is known to be installed.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
from evotorch.algorithms import CMAES
from evotorch.distributions import ExpSeparableGaussian, SymmetricSeparableGaussian
from torch import Tensor

__all__ = ["BLOCK", "BlockedCMAES", "BlockedPairs", "BlockedSNESGaussian", "blocks"]

BLOCK = 4096
"""Columns per block, a power of two: each column then takes the vectorised (or the tail) code path
it takes in the whole tensor (a width of 1,000 does not: the tests fail); 64 x 4096 floats are
1 MiB."""


def blocks(n: int, width: int = BLOCK) -> Iterator[slice]:
    """The column slices ``[0, width), [width, 2 width), ...`` covering ``n`` columns."""
    for a in range(0, n, width):
        yield slice(a, min(a + width, n))


def _gen(generator: Any) -> dict[str, Any]:
    """EvoTorch's generator argument (a ``Problem`` or a ``torch.Generator``) as ``normal_``'s."""
    return {} if generator is None else {"generator": getattr(generator, "generator", generator)}


class BlockedSNESGaussian(ExpSeparableGaussian):  # type: ignore[misc]
    """SNES's search distribution (EvoTorch's ``ExpSeparableGaussian``), blocked."""

    def _fill(self, out: Tensor, *, generator: Any = None) -> None:
        out.normal_(**_gen(generator))
        mu, sigma = self.mu, self.sigma
        for b in blocks(out.shape[1]):  # out *= sigma; out += mu
            out[:, b].mul_(sigma[b]).add_(mu[b])

    def _compute_gradients(self, samples: Tensor, weights: Tensor, ranking_used: str | None
                           ) -> dict[str, Tensor]:
        if ranking_used != "nes":
            weights = weights / torch.sum(torch.abs(weights))
        mu, sigma = self.mu, self.sigma
        w = weights.unsqueeze(1)  # [P, 1]
        mu_grad, sigma_grad = torch.empty_like(mu), torch.empty_like(mu)
        for b in blocks(samples.shape[1]):
            scaled = samples[:, b] - mu[b]  # [P, block]
            torch.sum(scaled * w, 0, out=mu_grad[b])
            raw = scaled.div_(sigma[b])
            torch.sum(raw.pow_(2).sub_(1).mul_(w), 0, out=sigma_grad[b])
        return {"mu": mu_grad, "sigma": sigma_grad}


class BlockedPairs(SymmetricSeparableGaussian):  # type: ignore[misc]
    """PGPE's search distribution (EvoTorch's ``SymmetricSeparableGaussian``), blocked; its pairs
    drawn as one contiguous block of normals and then interleaved: the same distribution as
    EvoTorch's, other random numbers.  EvoTorch 0.6.1 calls ``normal_`` on the strided view
    ``out[0::2]``, which took 121 ms a generation on ik's network against 33 ms contiguous (on the
    machine of the compare tables before the sixth session)."""

    def _fill(self, out: Tensor, *, generator: Any = None) -> None:
        z = torch.empty((out.shape[0] // 2, *out.shape[1:]), dtype=out.dtype, device=out.device)
        z.normal_(**_gen(generator))
        mu, sigma = self.mu, self.sigma
        for b in blocks(out.shape[1]):
            zb = z[:, b].mul_(sigma[b])
            torch.add(mu[b], zb, out=out[0::2, b])
            torch.sub(mu[b], zb, out=out[1::2, b])

    def _compute_gradients(self, samples: Tensor, weights: Tensor, ranking_used: str | None
                           ) -> dict[str, Tensor]:
        if "parenthood_ratio" in self.parameters:
            return super()._compute_gradients(samples, weights, ranking_used)  # type: ignore[no-any-return]
        if ranking_used not in ("centered", "normalized"):
            weights = weights - torch.mean(weights)
        fdplus, fdminus = weights[0::2], weights[1::2]
        w_mu, w_sigma = ((fdplus - fdminus) / 2).unsqueeze(1), ((fdplus + fdminus) / 2).unsqueeze(1)
        mu, sigma = self.mu, self.sigma
        sigma2 = sigma**2
        mu_grad, sigma_grad = torch.empty_like(mu), torch.empty_like(mu)
        for b in blocks(samples.shape[1]):
            scaled = samples[0::2, b] - mu[b]  # [P / 2, block]
            torch.sum(scaled * w_mu, 0, out=mu_grad[b])
            torch.sum(scaled.pow_(2).sub_(sigma2[b]).div_(sigma[b]).mul_(w_sigma), 0, out=sigma_grad[b])
        return {"mu": self._divide_grad("mu", mu_grad, weights),
                "sigma": self._divide_grad("sigma", sigma_grad, weights)}


class BlockedCMAES(CMAES):  # type: ignore[misc]
    """EvoTorch's CMA-ES; where it is separable (a diagonal covariance) its sampling and its
    centre and covariance updates are blocked.  The full-covariance case is EvoTorch's own."""

    m: Tensor  # EvoTorch's attributes, set in its __init__
    C: Tensor
    _buffers: tuple[Tensor, ...] | None = None

    def sample_distribution(self, num_samples: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """EvoTorch's ``(zs, ys, xs)``; separable: in three buffers that the next call overwrites
        (EvoTorch's step consumes them within the generation: ``set_values`` copies ``xs``)."""
        if not self.separable:
            return super().sample_distribution(num_samples)  # type: ignore[no-any-return]
        shape = (self.popsize if num_samples is None else num_samples, self._problem.solution_length)
        if self._buffers is None or self._buffers[0].shape != shape:
            self._buffers = tuple(self._problem.make_empty(*shape) for _ in range(3))  # reused across steps
        zs, ys, xs = self._buffers  # the generation's samples, consumed within its step
        zs.normal_(generator=self._problem.generator)  # EvoTorch's make_gaussian(num_solutions=...)
        A, m, sigma = self.A, self.m, self.sigma
        for b in blocks(shape[1]):  # ys = A zs; xs = m + sigma ys
            y = torch.mul(A[b], zs[:, b], out=ys[:, b])
            torch.mul(sigma, y, out=xs[:, b]).add_(m[b])
        return zs, ys, xs

    def update_m(self, zs: Tensor, ys: Tensor, assigned_weights: Tensor) -> tuple[Tensor, Tensor]:
        if not self.separable:
            return super().update_m(zs, ys, assigned_weights)  # type: ignore[no-any-return]
        top = torch.topk(assigned_weights, k=self.mu)
        w = top.values.unsqueeze(-1)  # [mu, 1]
        local, shaped = torch.empty_like(self.m), torch.empty_like(self.m)
        for b in blocks(zs.shape[1]):  # the weighted recombinations of the best mu
            torch.sum(w * zs[:, b][top.indices], dim=0, out=local[b])
            torch.sum(w * ys[:, b][top.indices], dim=0, out=shaped[b])
        self.m = self.m + self.c_m * self.sigma * shaped
        return local, shaped

    def update_C(self, zs: Tensor, ys: Tensor, assigned_weights: Tensor, h_sig: Tensor) -> None:
        if not self.separable:
            super().update_C(zs, ys, assigned_weights, h_sig)
            return
        d = self._problem.solution_length
        if self.active:  # Active CMA-ES reweights the negative weights
            assigned_weights = torch.where(
                assigned_weights > 0, assigned_weights,
                d * assigned_weights / torch.norm(zs, dim=-1).pow(2.0))
        c1a = self.c_1 * (1 - (1 - h_sig**2) * self.c_c * (2 - self.c_c))  # adjust for variance loss
        r1_update = c1a * (self.p_c.pow(2.0) - self.C)  # rank-1
        w, C = assigned_weights.unsqueeze(-1), self.C
        rank_mu = torch.empty_like(C)
        for b in blocks(ys.shape[1]):
            torch.sum(ys[:, b].pow(2.0).sub_(C[b]).mul_(w), dim=0, out=rank_mu[b])
        self.C = self.C + r1_update + self.c_mu * rank_mu
