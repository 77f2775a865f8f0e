"""Evolution strategies on a flattened network (EvoTorch): the black-box peers of CNT (issue 29).

The same network factory and critic as CNT: a solution is the network's parameter vector, its
fitness the critic's mean score over a batch of inputs, the same batch for the whole population
of a generation and a fresh one per generation.  So a generation costs ``popsize * batch``
critic evaluations, one scored output row each (docs/compare.md).  The whole population runs
in one vectorised forward (``torch.func.vmap`` over ``functional_call``) and one critic call
``y: [popsize, batch, out]``.  Searchers: PGPE with ClipUp (Sehnke et al. 2010; Toklu et al.
2020), SNES (Schaul et al. 2011), CEM, and CMA-ES (Hansen 2016; separable, i.e. diagonal, above
``SEPARABLE_ABOVE`` parameters).  SNES's, PGPE's and separable CMA-ES's per-generation tensor
work runs in cache-sized column blocks (:mod:`~cntrain.baselines.es_blocked`): SNES and CMA-ES
give EvoTorch's own bits, PGPE those of cntrain's contiguous pair sampler, on ik's network in
0.6-0.8x the time a generation (``cntrain bench es``).
Needs ``pip install 'cntrain[peers]'``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from .._extras import require_extra
from ..compare_core import CountedCritic, MethodRun, Tracker

__all__ = ["ALGORITHMS", "SEPARABLE_ABOVE", "ESSettings", "PopulationForward", "check_settings",
           "fresh_network", "population_problem", "train_es"]

Algorithm = Literal["pgpe", "snes", "cem", "cmaes"]
ALGORITHMS: tuple[Algorithm, ...] = ("pgpe", "snes", "cem", "cmaes")
SEPARABLE_ABOVE = 2000
"""CMA-ES keeps a diagonal covariance for networks with more parameters than this."""


@dataclass(frozen=True)
class ESSettings:
    """One setting of an ES method (a point of its tuning grid)."""

    popsize: int = 64
    """Solutions per generation (PGPE: even, symmetric pairs)."""
    batch: int = 32
    """Inputs per fitness evaluation (the same for the whole generation)."""
    stdev_init: float = 0.02
    """Initial standard deviation of the search distribution, per parameter."""
    center_lr: float | None = None
    """PGPE: ClipUp's step size (max speed = 2x); SNES: centre learning rate (None: its default)."""


class PopulationForward:
    """``(flat [P, n], x [B, in]) -> y [P, B, out]``: ``P`` parameter vectors of ``net`` at once."""

    def __init__(self, net: nn.Module) -> None:
        self.net = net
        self.names = [name for name, _ in net.named_parameters()]
        self.shapes = [p.shape for p in net.parameters()]
        self.sizes = [p.numel() for p in net.parameters()]

    def __call__(self, flat: Tensor, x: Tensor) -> Tensor:
        def one(vec: Tensor) -> Tensor:
            parts = torch.split(vec, self.sizes)
            params = {n: t.view(s) for n, t, s in zip(self.names, parts, self.shapes, strict=True)}
            out: Tensor = torch.func.functional_call(self.net, params, (x,))
            return out

        y: Tensor = torch.func.vmap(one)(flat)
        return y


def _blocked(searcher: Any, distribution: type) -> Any:
    """``searcher`` with its search distribution's class swapped for ``distribution`` (a subclass
    of it in :mod:`~cntrain.baselines.es_blocked`); its next generations keep the class."""
    base, found = distribution.__base__, type(searcher._distribution)
    if found is not base:
        raise TypeError(f"{type(searcher).__name__}'s distribution is {found.__name__}, not "
                        f"{getattr(base, '__name__', base)}: is EvoTorch the version constraints.txt pins?")
    searcher._distribution.__class__ = distribution
    return searcher


def _searcher(algorithm: Algorithm, problem: Any, s: ESSettings, center: Tensor, fast: bool = True) -> Any:
    """EvoTorch's ``algorithm`` on ``problem`` with settings ``s`` from ``center``; ``fast``: its
    per-generation tensor work in cache-sized column blocks (:mod:`~cntrain.baselines.es_blocked`).
    False: EvoTorch's own, for the tests and ``cntrain bench es`` (SNES and CMA-ES: the same bits as
    blocked; PGPE: EvoTorch's strided sampler, other random numbers than the blocked contiguous one)."""
    algorithms = require_extra("evotorch.algorithms", "peers", f"the {algorithm} baseline")
    from . import es_blocked as blocked
    if algorithm == "pgpe":
        lr = 0.01 if s.center_lr is None else s.center_lr
        pgpe = algorithms.PGPE(problem, popsize=s.popsize, center_learning_rate=lr, stdev_learning_rate=0.1,
                               stdev_init=s.stdev_init, optimizer="clipup",
                               optimizer_config={"max_speed": 2 * lr}, center_init=center)
        return _blocked(pgpe, blocked.BlockedPairs) if fast else pgpe
    if algorithm == "snes":
        snes = algorithms.SNES(problem, popsize=s.popsize, stdev_init=s.stdev_init, center_init=center,
                               center_learning_rate=s.center_lr)
        return _blocked(snes, blocked.BlockedSNESGaussian) if fast else snes
    if algorithm == "cem":
        return algorithms.CEM(problem, popsize=s.popsize, parenthood_ratio=0.25, stdev_init=s.stdev_init,
                              center_init=center, stdev_max_change=0.2)  # no collapse in a few generations
    if algorithm == "cmaes":
        cmaes = blocked.BlockedCMAES if fast else algorithms.CMAES
        with warnings.catch_warnings():  # EvoTorch 0.6.1 copies center_init with torch.tensor(tensor)
            warnings.filterwarnings("ignore", "To copy construct from a tensor", UserWarning)
            return cmaes(problem, popsize=s.popsize, stdev_init=s.stdev_init, center_init=center,
                         separable=center.numel() > SEPARABLE_ABOVE)
    raise ValueError(f"unknown ES algorithm {algorithm!r}; choose one of {ALGORITHMS}")


def check_settings(algorithm: Algorithm, s: ESSettings) -> None:
    """``ValueError`` unless ``algorithm`` can run ``s``: popsize >= 2 (CEM: >= 8, its parents are
    the best quarter; PGPE: even, it samples symmetric pairs), batch >= 1, stdev_init > 0."""
    least = 8 if algorithm == "cem" else 2
    if s.popsize < least or (algorithm == "pgpe" and s.popsize % 2):
        why = {"cem": " (its parents are the best quarter)", "pgpe": " and even (PGPE samples pairs)"}
        raise ValueError(f"popsize must be >= {least}{why.get(algorithm, '')}, got {s.popsize}")
    if s.batch < 1 or not s.stdev_init > 0:
        raise ValueError(f"ES settings need batch >= 1 and stdev_init > 0: {s}")


def fresh_network(make_network: Callable[[], nn.Module], seed: int) -> tuple[nn.Module, Tensor]:
    """``make_network()`` seeded by ``seed`` (torch's global generator left as it was), frozen,
    and its flattened parameters ``[n]``: an ES search's start."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = make_network()
    for p in net.parameters():
        p.requires_grad_(False)
    return net, parameters_to_vector(net.parameters()).detach().clone()


def population_problem(
    net: nn.Module, sample: Callable[[int, torch.Generator], Tensor],
    critic: Callable[[Tensor, Tensor], Tensor], batch: int, seed: int,
) -> tuple[Any, CountedCritic]:
    """EvoTorch's ``Problem`` over ``net``'s flattened parameters (maximised): the fitness of a
    population ``[P, n]`` is the critic's mean over ``batch`` fresh inputs, the same for the whole
    population; with the counter of its critic evaluations.  Make it in a ``fork_rng`` seeded by
    ``seed``: EvoTorch's searchers also draw from torch's global generator."""
    evotorch = require_extra("evotorch", "peers", "the ES baselines")
    center = parameters_to_vector(net.parameters()).detach()
    forward, counted = PopulationForward(net), CountedCritic(critic)
    gen = torch.Generator().manual_seed(seed)

    def fitness(solutions: Tensor) -> Tensor:  # [P, n] -> [P]
        x = sample(batch, gen)
        with torch.no_grad():
            return counted(x, forward(solutions.to(center.dtype), x)).mean(dim=1)

    problem = evotorch.Problem("max", fitness, solution_length=center.numel(), initial_bounds=(-1.0, 1.0),
                               vectorized=True, dtype=center.dtype, seed=seed)
    return problem, counted


def train_es(
    algorithm: Algorithm, make_network: Callable[[], nn.Module],
    sample: Callable[[int, torch.Generator], Tensor],
    critic: Callable[[Tensor, Tensor], Tensor], *, budget: int, settings: ESSettings, seed: int,
    score: Callable[[nn.Module], float], points: int = 20,
) -> MethodRun:
    """Search ``make_network()``'s parameters with ``algorithm`` for ``budget // (popsize * batch)``
    generations, starting at a fresh network (seeded by ``seed``); ``score(net)``: validation error.

    Returns the best-validated centre of the search distribution (measured about ``points`` times)."""
    require_extra("evotorch", "peers", f"the {algorithm} baseline")
    s = settings
    check_settings(algorithm, s)
    net, center = fresh_network(make_network, seed)
    generations = budget // (s.popsize * s.batch)
    tracker = Tracker(score, budget, points)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)  # EvoTorch samples from torch's global generator
        problem, counted = population_problem(net, sample, critic, s.batch, seed)
        searcher = _searcher(algorithm, problem, s, center)
        tracker.measure(0, net)
        for _ in range(generations):
            searcher.step()
            if tracker.due(counted.evals):
                vector_to_parameters(torch.as_tensor(searcher.status["center"]).clone(), net.parameters())
                tracker.measure(counted.evals, net)
    vector_to_parameters(torch.as_tensor(searcher.status["center"]).clone(), net.parameters())
    info = {"generations": float(generations), "params": float(center.numel())}
    return tracker.finish(counted.evals, net, info)
