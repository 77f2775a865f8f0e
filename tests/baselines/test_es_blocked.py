"""The blocked ES kernels against EvoTorch's own: the same searchers, step for step, to the bit."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from torch import Tensor

evotorch = pytest.importorskip("evotorch")

from evotorch.distributions import SymmetricSeparableGaussian  # noqa: E402

from cntrain.baselines import es_blocked  # noqa: E402
from cntrain.baselines.es import SEPARABLE_ABOVE, ESSettings, _blocked, _searcher  # noqa: E402

N = 2 * es_blocked.BLOCK + 37  # two whole blocks and a ragged one, above SEPARABLE_ABOVE


class UnblockedPairs(SymmetricSeparableGaussian):  # type: ignore[misc]
    """PGPE's contiguous pair sampling as whole-tensor operations (the reference)."""

    def _fill(self, out: Tensor, *, generator: Any = None) -> None:
        z = torch.empty((out.shape[0] // 2, *out.shape[1:]), dtype=out.dtype, device=out.device)
        z.normal_(generator=generator.generator).mul_(self.sigma)
        out[0::2] = self.mu + z
        out[1::2] = self.mu - z


def _fitness(s: Tensor) -> Tensor:  # [P, n] -> [P]: a ranking that moves every generation
    return -(s - torch.linspace(-0.5, 0.5, s.shape[1])).pow(2).sum(-1) + 3 * s[:, :7].sin().sum(-1)


def _run(algorithm: str, fast: bool, generations: int) -> Any:
    torch.manual_seed(1)  # EvoTorch samples from torch's global generator too
    problem = evotorch.Problem("max", _fitness, solution_length=N, initial_bounds=(-1, 1), vectorized=True,
                               seed=3)
    settings = ESSettings(popsize=16, batch=1, stdev_init=0.05,
                          center_lr=0.02 if algorithm == "pgpe" else None)
    searcher = _searcher(algorithm, problem, settings, torch.linspace(-1, 1, N), fast=fast)  # type: ignore[arg-type]
    if algorithm == "pgpe" and not fast:
        searcher._distribution.__class__ = UnblockedPairs
    for _ in range(generations):
        searcher.step()
    return searcher


def test_blocks_cover_the_columns_in_order() -> None:
    assert list(es_blocked.blocks(10, 4)) == [slice(0, 4), slice(4, 8), slice(8, 10)]
    assert list(es_blocked.blocks(8, 4)) == [slice(0, 4), slice(4, 8)]
    assert list(es_blocked.blocks(3)) == [slice(0, 3)]
    assert N > SEPARABLE_ABOVE and N % es_blocked.BLOCK  # the test network has a ragged last block


def _same_state(fast: Any, plain: Any, algorithm: str) -> None:
    assert torch.equal(torch.as_tensor(fast.status["center"]), torch.as_tensor(plain.status["center"]))
    if algorithm == "cmaes":
        for name in ("C", "A", "sigma", "p_sigma", "p_c"):
            assert torch.equal(getattr(fast, name), getattr(plain, name)), name
    else:
        assert torch.equal(fast._distribution.sigma, plain._distribution.sigma)


@pytest.mark.parametrize("algorithm", ["snes", "pgpe", "cmaes"])
def test_blocked_searchers_take_evotorchs_steps_to_the_bit(algorithm: str) -> None:
    fast, plain = _run(algorithm, True, 6), _run(algorithm, False, 6)
    assert type(fast).__module__ == (es_blocked.__name__ if algorithm == "cmaes" else type(plain).__module__)
    assert type(plain).__module__.startswith("evotorch")
    assert not torch.equal(torch.as_tensor(fast.status["center"]), torch.linspace(-1, 1, N))  # it moved
    _same_state(fast, plain, algorithm)
    if algorithm == "cmaes":
        assert fast.separable and plain.separable
    else:
        assert type(fast._distribution).__module__ == es_blocked.__name__  # the next generations keep it


@pytest.mark.parametrize("threads", [2, 4])
def test_blocked_searchers_match_at_other_thread_counts(threads: int) -> None:
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for algorithm in ("snes", "pgpe", "cmaes"):
            _same_state(_run(algorithm, True, 3), _run(algorithm, False, 3), algorithm)
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("ranking", [None, "nes", "centered", "linear"])
def test_blocked_gradients_match_evotorchs_under_every_ranking(ranking: str | None) -> None:
    from evotorch.distributions import ExpSeparableGaussian

    g = torch.Generator().manual_seed(0)
    mu, sigma = torch.randn(N, generator=g), torch.rand(N, generator=g) + 0.1
    samples, weights = torch.randn(16, N, generator=g), torch.randn(16, generator=g)
    for blocked, plain in ((es_blocked.BlockedSNESGaussian, ExpSeparableGaussian),
                           (es_blocked.BlockedPairs, SymmetricSeparableGaussian)):
        params = {"mu": mu, "sigma": sigma}
        if plain is SymmetricSeparableGaussian:
            params |= {"divide_mu_grad_by": "num_directions", "divide_sigma_grad_by": "num_directions"}
        a = blocked(params)._compute_gradients(samples, weights, ranking)
        b = plain(params)._compute_gradients(samples, weights, ranking)
        assert torch.equal(a["mu"], b["mu"]) and torch.equal(a["sigma"], b["sigma"]), (blocked, ranking)


def test_full_covariance_cmaes_is_evotorchs_own() -> None:
    def run(fast: bool) -> Any:
        torch.manual_seed(1)
        problem = evotorch.Problem("max", _fitness, solution_length=50, initial_bounds=(-1, 1),
                                   vectorized=True, seed=3)
        searcher = _searcher("cmaes", problem, ESSettings(16, 1, 0.05), torch.linspace(-1, 1, 50), fast=fast)
        for _ in range(4):
            searcher.step()
        return searcher

    fast, plain = run(True), run(False)
    assert not fast.separable and fast.C.shape == (50, 50)
    _same_state(fast, plain, "cmaes")


def test_a_distribution_of_another_class_is_refused() -> None:
    searcher = _run("snes", False, 0)
    with pytest.raises(TypeError, match="constraints.txt"):
        _blocked(searcher, es_blocked.BlockedPairs)
