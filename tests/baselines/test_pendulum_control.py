import math

import numpy as np
import pytest
import torch

from cntrain.baselines.pendulum_control import CEMPlanner, DPController, RolloutPlanner
from cntrain.tasks import pendulum as pend


def _obs(th: float, w: float) -> np.ndarray:
    return np.array([[math.cos(th), math.sin(th), w]], dtype=np.float32)


def test_dp_values_bound_and_greedy_rollout_matches_value() -> None:
    dp = DPController(n_theta=120, n_speed=121, n_torques=21, steps=40)  # th = 0 and thdot = 0 on the grid
    assert float(dp.values.max()) <= 0.0
    # upright at rest: nothing to pay
    assert dp.value(_obs(0.0, 0.0), 0)[0] == pytest.approx(0.0, abs=1e-6)
    # hanging down: the greedy policy's return on the true model is close to the grid's value-to-go
    x = torch.as_tensor(_obs(math.pi - 0.1, 0.0), dtype=torch.float64)
    th, w = pend.obs_to_state(x)
    total = 0.0
    for t in range(40):
        u = dp(pend.state_to_obs(th, w).numpy(), t)[:, 0]
        th, w, r = pend.step(th, w, torch.as_tensor(u, dtype=torch.float64))
        total += float(r[0])
    v0 = float(dp.value(_obs(math.pi - 0.1, 0.0), 0)[0])
    assert total == pytest.approx(v0, rel=0.03)
    zero = float(pend.rollout(x, torch.zeros(1, 40, dtype=torch.float64))[0][0])
    assert total > zero + 10


def test_dp_rejects_tiny_grids() -> None:
    with pytest.raises(ValueError, match="grid"):
        DPController(n_theta=2)


def test_cem_plans_beat_zero_and_random_plans_and_are_seeded() -> None:
    obs = pend.sample_states(8, torch.Generator().manual_seed(0)).numpy()
    cem = CEMPlanner(population=200, elites=20, iterations=6, seed=3)
    plan = cem(obs, 0)
    assert plan.shape == (8, 25) and np.abs(plan).max() <= 2.0
    x = torch.as_tensor(obs, dtype=torch.float64)
    ours = pend.rollout(x, torch.as_tensor(plan, dtype=torch.float64))[0]
    zero = pend.rollout(x, torch.zeros(8, 25, dtype=torch.float64))[0]
    rand = pend.rollout(x, torch.rand(50, 8, 25, dtype=torch.float64) * 4 - 2)[0].amax(0)
    assert bool((ours >= zero - 1e-6).all()) and bool((ours >= rand - 1e-6).all())
    np.testing.assert_array_equal(plan, cem(obs, 0))


def test_dp_greedy_plan_follows_the_greedy_policy_open_loop() -> None:
    dp = DPController(n_theta=40, n_speed=41, n_torques=5, steps=30)
    obs = pend.sample_states(6, torch.Generator().manual_seed(5)).numpy()
    th, w = pend.obs_to_state(torch.as_tensor(obs, dtype=torch.float64))
    plan = dp.greedy_plan(th, w, 4, t=3)
    assert plan.shape == (6, 4)
    for k in range(4):  # each torque is what the controller itself picks at that step and state
        u = torch.as_tensor(dp(pend.state_to_obs(th, w).numpy(), 3 + k)[:, 0], dtype=torch.float64)
        torch.testing.assert_close(plan[:, k], u)
        th, w, _ = pend.step(th, w, plan[:, k])


def _weak_network() -> torch.nn.Module:
    torch.manual_seed(3)
    return pend.make_policy(hidden=(8,), horizon=10).eval()  # untrained: a poor controller


def test_rollout_planner_never_flies_worse_than_its_base_on_the_model() -> None:
    # the rollout algorithm's improvement property: on the (deterministic) model every episode
    # returns at least what the base controller returns from the same start
    net = _weak_network()
    base = pend.network_planner(net)
    x0 = pend.reset_states(32, torch.Generator().manual_seed(1))
    r_base = pend.simulate_planner(base, x0, apply=5, steps=40)
    rollout = RolloutPlanner(base, base_apply=5, candidates=8, sigma=0.6, apply=5, steps=40, seed=2)
    r_roll = pend.simulate_planner(rollout, x0, apply=5, steps=40)
    assert bool((r_roll >= r_base - 1e-9).all())
    assert float((r_roll - r_base).mean()) > 1.0  # and it finds better torques, not only ties


def test_rollout_planner_with_one_candidate_returns_the_base_torques_and_is_seeded() -> None:
    net = _weak_network()
    obs = pend.sample_states(6, torch.Generator().manual_seed(0)).numpy()
    own = pend.network_planner(net)(obs, 0)[:, :5]
    one = RolloutPlanner(pend.network_planner(net), candidates=1, steps=40)(obs, 0)
    np.testing.assert_allclose(one, own, atol=1e-6)
    a = RolloutPlanner(pend.network_planner(net), candidates=8, steps=40, seed=4)(obs, 10)
    b = RolloutPlanner(pend.network_planner(net), candidates=8, steps=40, seed=4)(obs, 10)
    c = RolloutPlanner(pend.network_planner(net), candidates=8, steps=40, seed=5)(obs, 10)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (6, 5) and not np.array_equal(a, c)
    assert float(np.abs(a).max()) <= 2.0


def test_rollout_planner_improves_a_one_step_base_too() -> None:
    # a one-torque controller (like an SB3 actor, base_apply 1): zero torque always
    def zero(obs: np.ndarray, t: int) -> np.ndarray:
        return np.zeros((len(obs), 1), dtype=np.float32)

    x0 = pend.reset_states(16, torch.Generator().manual_seed(2))
    r_zero = pend.simulate_planner(zero, x0, apply=1, steps=20)
    rollout = RolloutPlanner(zero, base_apply=1, candidates=6, sigma=1.0, apply=5, steps=20)
    assert bool((pend.simulate_planner(rollout, x0, apply=5, steps=20) >= r_zero - 1e-9).all())


@pytest.mark.parametrize(
    ("kw", "message"),
    [({"candidates": 0}, "candidates"), ({"sigma": -1.0}, "sigma"), ({"sigma": math.inf}, "sigma"),
     ({"apply": 7}, "apply=7"), ({"base_apply": 0}, "base_apply")],
)
def test_rollout_planner_rejects_bad_settings(kw: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        RolloutPlanner(pend.network_planner(_weak_network()), **kw)  # type: ignore[arg-type]
