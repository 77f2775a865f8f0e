import torch

from cntrain.baselines.jacobian_ik import jacobian_ik
from cntrain.tasks.ik import target_sampler
from cntrain.tasks.kinematics import KinematicChain, sawyer
from tests.tasks.test_kinematics import TWO_LINK

CHAIN = sawyer()


def test_solves_reachable_targets_to_1mm_within_limits() -> None:
    x = target_sampler(CHAIN)(64, torch.Generator().manual_seed(0))
    res = jacobian_ik(CHAIN, x, retries=3, max_iterations=40)
    assert res.q.shape == (64, 7) and res.success_rate > 0.95
    assert float(res.error[res.converged].max()) < 1e-3
    assert bool((res.q >= CHAIN.lower.float() - 1e-6).all() and (res.q <= CHAIN.upper.float() + 1e-6).all())
    assert res.seconds_per_solution > 0


def test_out_of_reach_target_is_reported_not_raised() -> None:
    x = torch.tensor([[3.0, 0.0, 0.3], [0.6, 0.2, 0.5]])
    res = jacobian_ik(CHAIN, x, retries=2, max_iterations=30)
    assert not bool(res.converged[0]) and float(res.error[0]) > 1.5
    assert bool(torch.isfinite(res.q).all())


def test_three_joint_chain_with_singular_configurations_solves() -> None:
    # A 3-joint chain has a rank-deficient J J^T; with the library's 1e-9 damping the float32
    # solve raised "input matrix is singular" on these targets.
    chain = KinematicChain(TWO_LINK, "tip")
    q = chain.sample(200, torch.Generator().manual_seed(1), torch.float64)
    res = jacobian_ik(chain, chain.fk(q), retries=2, max_iterations=30)
    assert res.success_rate > 0.95 and bool(torch.isfinite(res.q).all())
