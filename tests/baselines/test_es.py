"""EvoTorch searchers on a flattened network (cntrain.baselines.es): they learn, and a generation
costs exactly popsize * batch critic evaluations."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor, nn

pytest.importorskip("evotorch")

from cntrain.baselines.es import ALGORITHMS, ESSettings, PopulationForward, train_es  # noqa: E402
from cntrain.compare_core import val_error  # noqa: E402
from cntrain.nets import mlp  # noqa: E402

W = torch.tensor([[1.5], [-2.0]])


def sample(batch_size: int, generator: torch.Generator) -> Tensor:
    return torch.rand(batch_size, 2, generator=generator) * 2 - 1


def critic(x: Tensor, y: Tensor) -> Tensor:  # [B, 2], [N, B, 1] -> [N, B]: minus the error to a linear map
    return -((x @ W).unsqueeze(0) - y).abs().squeeze(-1)


def make() -> nn.Module:
    return mlp(2, [8], 1)


X_VAL = sample(500, torch.Generator().manual_seed(1))


def score(net: nn.Module) -> float:
    return val_error(critic, net, X_VAL)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_each_searcher_improves_on_its_start(algorithm: str) -> None:
    lr = 0.05 if algorithm == "pgpe" else None
    settings = ESSettings(popsize=16, batch=16, stdev_init=0.1, center_lr=lr)
    run = train_es(algorithm, make, sample, critic, budget=16 * 16 * 60, settings=settings,  # type: ignore[arg-type]
                   seed=0, score=score, points=4)
    start = run.curve[0][2]  # the fresh network's validation error
    # measured (seed 0): start 1.14; pgpe 0.08, snes 0.07, cem 0.53, cmaes 0.14
    assert score(run.network) < 0.6 * start, (algorithm, start, score(run.network))


def test_evaluations_are_popsize_times_batch_times_generations() -> None:
    settings = ESSettings(popsize=10, batch=7, stdev_init=0.1)
    budget = 10 * 7 * 5 + 69  # not a multiple: the last, incomplete generation is not run
    for algorithm in ("snes", "cmaes"):
        run = train_es(algorithm, make, sample, critic, budget=budget, settings=settings, seed=3,  # type: ignore[arg-type]
                       score=score, points=2)
        assert run.evals == 10 * 7 * 5
        assert run.info["generations"] == 5


def test_population_forward_matches_the_network() -> None:
    net = make()
    flat = torch.nn.utils.parameters_to_vector(net.parameters()).detach()
    x = sample(5, torch.Generator().manual_seed(0))
    y = PopulationForward(net)(torch.stack([flat, 2 * flat]), x)
    assert y.shape == (2, 5, 1)
    torch.testing.assert_close(y[0], net(x))
    assert not torch.allclose(y[1], y[0])


def test_pgpe_samples_antithetic_pairs_of_its_gaussian_from_one_contiguous_block() -> None:
    import evotorch

    from cntrain.baselines.es import _searcher

    n = 4000
    problem = evotorch.Problem("max", lambda s: -s.pow(2).sum(-1), solution_length=n, initial_bounds=(-1, 1),
                               vectorized=True, seed=0)
    center = torch.linspace(-1, 1, n)
    settings = ESSettings(popsize=200, batch=1, stdev_init=0.3, center_lr=0.01)
    pgpe = _searcher("pgpe", problem, settings, center)
    pop = pgpe._distribution.sample(200, generator=problem)  # [200, n]
    assert torch.allclose(pop[0::2] + pop[1::2], 2 * center.expand(100, n), atol=1e-6)  # mu + s z, mu - s z
    z = (pop[0::2] - center) / 0.3  # 400,000 draws: mean 0 +- 0.005, std 1 +- 0.005
    assert abs(float(z.mean())) < 0.005 and abs(float(z.std()) - 1) < 0.005
    pgpe.step()
    assert type(pgpe._distribution).__name__ == "BlockedPairs"  # the next generations keep it
