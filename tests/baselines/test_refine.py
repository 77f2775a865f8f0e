"""Network-seeded Jacobian refinement (``refine_ik``, ``RefinedIK``): exact, within the limits,
fallbacks flagged, on the Sawyer and on a 3-joint revolute/prismatic/continuous chain."""

import pytest
import torch

from cntrain.baselines.jacobian_ik import refine_ik
from cntrain.solve import RefinedIK
from cntrain.tasks.ik import make_network, target_sampler
from cntrain.tasks.kinematics import KinematicChain, sawyer
from tests.tasks.test_kinematics import TWO_LINK

SAWYER = sawyer()
MIXED = KinematicChain(TWO_LINK, "tip")


def _within_limits(chain: KinematicChain, q: torch.Tensor) -> bool:
    q = q.double()
    return bool((q >= chain.lower - 1e-6).all() and (q <= chain.upper + 1e-6).all())


def _noisy_seeds(chain: KinematicChain, n: int, sigma: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Reachable targets ``[n, 3]`` and starts ``[n, D]`` ``sigma`` rad/m (uniform) around their
    configurations, clamped into the limits: a stand-in for a network's answer."""
    gen = torch.Generator().manual_seed(seed)
    q = chain.sample(n, gen)
    noise = sigma * (2 * torch.rand(q.shape, generator=gen) - 1)
    return chain.fk(q), (q + noise).clamp(chain.lower.float(), chain.upper.float())


@pytest.mark.parametrize("chain", [SAWYER, MIXED], ids=["sawyer", "mixed"])
def test_refinement_from_near_seeds_is_exact_within_limits_and_deterministic(chain: KinematicChain) -> None:
    x, q0 = _noisy_seeds(chain, 300, 0.05, seed=1)
    seed_err = (chain.fk(q0.double()) - x.double()).norm(dim=-1)
    assert float(seed_err.mean()) > 5e-3  # the seeds are centimetres off
    res = refine_ik(chain, x, q0, iterations=5)
    assert res.q.shape == (300, chain.dof) and res.success_rate == 1.0
    assert float(res.error.max()) < 1e-3 and _within_limits(chain, res.q)
    assert float((res.error - (chain.fk(res.q.double()) - x.double()).norm(dim=-1)).abs().max()) < 1e-12
    assert int(res.fell_back.sum()) <= 15  # nearly all solved from the one start
    again = refine_ik(chain, x, q0, iterations=5)
    assert torch.equal(again.q, res.q) and torch.equal(again.fell_back, res.fell_back)


def test_bad_seeds_fall_back_and_are_flagged() -> None:
    x = target_sampler(SAWYER)(40, torch.Generator().manual_seed(2))
    q0 = SAWYER.lower.float().expand(40, -1)  # every joint at its lower limit: far from most targets
    res = refine_ik(SAWYER, x, q0, iterations=1)
    assert res.success_rate == 1.0 and bool(res.fell_back.any()) and _within_limits(SAWYER, res.q)
    alone = refine_ik(SAWYER, x, q0, iterations=1, fallback=False)
    assert not bool(alone.fell_back.any())
    missed = ~alone.converged
    assert bool(missed.any()) and bool((alone.error[missed] >= 1e-3).all())  # flagged, error reported
    assert torch.equal(res.fell_back, missed)  # exactly the misses fell back


def test_out_of_reach_target_is_flagged_not_raised() -> None:
    x = torch.tensor([[3.0, 0.0, 0.3], [0.6, 0.2, 0.5]])
    q0 = SAWYER.neutral.float().expand(2, -1)
    res = refine_ik(SAWYER, x, q0, iterations=3, fallback_retries=2, fallback_iterations=10)
    assert res.fell_back.tolist()[0] and not res.converged.tolist()[0] and float(res.error[0]) > 1.5
    assert res.converged.tolist()[1] and bool(torch.isfinite(res.q).all())


def test_zero_iterations_only_measures_or_falls_back() -> None:
    x, q = _noisy_seeds(SAWYER, 8, 0.0, seed=3)  # exact seeds
    res = refine_ik(SAWYER, x, q, iterations=0, fallback=False)
    assert res.success_rate == 1.0 and torch.equal(res.q, q)


def test_refined_ik_with_a_tiny_trained_network_on_another_chain() -> None:
    torch.manual_seed(0)
    net = make_network(MIXED, (32, 32))
    sample = target_sampler(MIXED)
    gen = torch.Generator().manual_seed(0)
    for _ in range(60):  # the gradient oracle by plain SGD, briefly: the network lands centimetres off
        x = sample(128, gen)
        net.zero_grad()
        (MIXED.fk(net(x)) - x).norm(dim=-1).mean().backward()
        with torch.no_grad():
            for p in net.parameters():
                p -= 0.05 * p.grad
    x = sample(500, torch.Generator().manual_seed(9))
    ik = RefinedIK(net, MIXED, iterations=5)
    res = ik(x)
    assert int(res.fell_back.sum()) < 100  # most from the network's answer alone
    assert res.q.shape == (500, 3) and res.success_rate == 1.0 and _within_limits(MIXED, res.q)
    assert res.wall_s > 0 and float(res.error.max()) < 1e-3
    with torch.no_grad():
        assert float((MIXED.fk(net(x)) - x).norm(dim=-1).mean()) > 1e-3  # the refinement did the work
    with pytest.raises(ValueError, match=r"\[M, 3\]"):
        ik(torch.zeros(4, 2))


@pytest.mark.parametrize("kwargs, msg", [
    ({"q0": torch.zeros(3, 6)}, "q0 must have shape"), ({"iterations": -1}, "iterations must be >= 0"),
    ({"tolerance": 0.0}, "tolerance > 0"), ({"q0": torch.full((3, 7), float("nan"))}, "finite"),
])
def test_bad_input_fails_before_work(kwargs: dict, msg: str) -> None:
    args = {"chain": SAWYER, "targets": torch.zeros(3, 3), "q0": torch.zeros(3, 7), **kwargs}
    with pytest.raises(ValueError, match=msg):
        refine_ik(**args)


def test_per_target_starts_in_chunks_equal_a_loop_of_single_targets() -> None:
    # the batched per-target start (initial_config [M, 1, D]) against the plain loop: each target
    # refined alone from its own start; and the same answers whatever the chunk size
    x, q0 = _noisy_seeds(SAWYER, 20, 0.05, seed=3)
    batched = refine_ik(SAWYER, x, q0, iterations=5, fallback=False, chunk=7)  # 3 chunks: 7, 7, 6
    whole = refine_ik(SAWYER, x, q0, iterations=5, fallback=False, chunk=2048)
    assert torch.allclose(batched.q, whole.q, atol=1e-5) and torch.equal(batched.converged, whole.converged)
    for i in range(20):
        one = refine_ik(SAWYER, x[i : i + 1], q0[i : i + 1], iterations=5, fallback=False)
        assert torch.allclose(one.q[0], batched.q[i], atol=1e-5), i
        assert bool(one.converged[0]) == bool(batched.converged[i]), i
