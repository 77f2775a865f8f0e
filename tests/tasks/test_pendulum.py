import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from cntrain.tasks import pendulum as pend


def test_matches_gymnasium_step_by_step_with_clipping() -> None:
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        th, thdot = rng.uniform(-2 * math.pi, 2 * math.pi), rng.uniform(-9, 9)  # beyond the limits too
        u = rng.uniform(-4, 4)  # torques beyond +-2 exercise the clip
        env.state = np.array([th, thdot])
        _, reward, *_ = env.step(np.array([u], dtype=np.float32))
        new_th, new_thdot, r = pend.step(
            torch.tensor(th, dtype=torch.float64),
            torch.tensor(thdot, dtype=torch.float64),
            torch.tensor(float(np.float32(u)), dtype=torch.float64),
        )
        assert float(new_th) == pytest.approx(env.state[0], abs=1e-5)
        assert float(new_thdot) == pytest.approx(env.state[1], abs=1e-5)
        assert float(r) == pytest.approx(reward, abs=1e-5)


def test_rollout_sum_matches_gymnasium_episode() -> None:
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=3)
    start = torch.tensor(obs, dtype=torch.float64).unsqueeze(0)  # [1, 3]
    actions = np.random.default_rng(1).uniform(-2, 2, size=25).astype(np.float32)
    total = sum(float(env.step(np.array([a]))[1]) for a in actions)
    ret, _, thdot = pend.rollout(start, torch.tensor(actions, dtype=torch.float64).view(1, 1, 25))
    assert float(ret[0, 0]) == pytest.approx(total, abs=1e-4)  # the observation is float32
    assert float(thdot[0, 0]) == pytest.approx(float(env.unwrapped.state[1]), abs=1e-4)


def test_v0_order_advances_with_unclipped_speed() -> None:
    th, thdot, u = torch.tensor(math.pi / 2), torch.tensor(7.9), torch.tensor(2.0)
    # accel = 15 sin(pi/2) + 3 * 2 = 21; thdot + 21 * 0.05 = 8.95
    th1, v1, _ = pend.step(th, thdot, u)
    th0, v0, _ = pend.step(th, thdot, u, pend.PendulumDynamics(order="v0"))
    assert float(v1) == pytest.approx(8.0) and float(v0) == pytest.approx(8.0)
    assert float(th1) == pytest.approx(math.pi / 2 + 8.0 * 0.05)
    assert float(th0) == pytest.approx(math.pi / 2 + 8.95 * 0.05)


def test_reward_uses_normalized_angle_and_state_before_step() -> None:
    _, _, r = pend.step(torch.tensor(2 * math.pi + 0.5), torch.tensor(1.0), torch.tensor(3.0))
    assert float(r) == pytest.approx(-(0.25 + 0.1 + 0.001 * 4.0))


def test_critic_scores_every_network_and_state() -> None:
    critic = pend.make_critic()
    x = pend.sample_states(4, torch.Generator().manual_seed(0))
    y = torch.zeros(3, 4, 25)
    s = critic(x, y)
    assert s.shape == (3, 4) and torch.all(s[0] == s[1])
    upright = pend.state_to_obs(torch.zeros(1), torch.zeros(1))
    assert float(critic(upright, torch.zeros(1, 1, 25))[0, 0]) == 0.0


def test_sampled_states_cover_the_range() -> None:
    x = pend.sample_states(5000, torch.Generator().manual_seed(0))
    th, thdot = pend.obs_to_state(x)
    assert th.min() < -3.0 and th.max() > 3.0 and thdot.abs().max() > 7.9 and thdot.abs().max() <= 8.0
    assert torch.allclose(x[:, 0] ** 2 + x[:, 1] ** 2, torch.ones(5000), atol=1e-5)


def test_run_episodes_matches_a_hand_stepped_gymnasium_episode() -> None:
    def planner(obs: np.ndarray, t: int) -> np.ndarray:  # a torque that depends on state and time
        return np.tile(np.clip(-obs[:, 2:3] + 0.01 * t, -2, 2), (1, 5)).astype(np.float32)

    returns, theta = pend.run_episodes(planner, [7, 8], apply=5, record_theta=True)
    assert theta is not None and theta.shape == (2, 201)
    for e, seed in enumerate([7, 8]):
        env = gym.make("Pendulum-v1")
        obs, _ = env.reset(seed=seed)
        total = 0.0
        for t0 in range(0, 200, 5):
            u = planner(obs[None].astype(np.float32), t0)[0]
            for k in range(5):
                obs, r, *_ = env.step(u[k : k + 1])
                total += float(r)
        assert returns[e] == pytest.approx(total, abs=1e-9)
        assert theta[e, -1] == pytest.approx(math.atan2(obs[1], obs[0]), abs=1e-6)


def test_run_episodes_rejects_bad_apply_and_bad_plans() -> None:
    with pytest.raises(ValueError, match="divide"):
        pend.run_episodes(lambda o, t: np.zeros((len(o), 25)), [0], apply=7)
    with pytest.raises(ValueError, match="planner returned shape"):
        pend.run_episodes(lambda o, t: np.zeros((len(o), 2)), [0], apply=5)


def test_summarize_hand_values() -> None:
    s = pend.summarize(np.array([-1.0, -4.0]))
    assert s == {"mean": -2.5, "std": 1.5, "geomean": pytest.approx(-2.0), "episodes": 2}
    r = np.array([-10.0] * 100 + [-1.0] * 100)
    assert pend.summarize(r, window=100)["best_window_mean"] == pytest.approx(-1.0)


def test_policy_outputs_bounded_torques() -> None:
    torch.manual_seed(0)
    net = pend.make_policy(horizon=25)
    for p in net.parameters():
        p.data.mul_(50)  # saturate
    y = net(pend.sample_states(64, torch.Generator().manual_seed(0)))
    assert (
        y.shape == (64, 25) and float(y.detach().abs().max()) <= 2.0 and float(y.detach().abs().max()) > 1.9
    )


def test_simulated_episodes_match_the_real_env() -> None:
    torch.manual_seed(0)
    net = pend.make_policy(horizon=10)
    seeds = [11, 12, 13]
    real, _ = pend.run_episodes(pend.network_planner(net), seeds, apply=5)
    obs = torch.as_tensor(np.stack([gym.make("Pendulum-v1").reset(seed=s)[0] for s in seeds]))
    sim = pend.simulate_episodes(net, obs, apply=5)
    np.testing.assert_allclose(sim.numpy(), real, rtol=1e-3)


def test_visited_states_are_the_observations_the_network_was_queried_on() -> None:
    torch.manual_seed(0)
    net = pend.make_policy(horizon=10)
    obs = pend.reset_states(4, torch.Generator().manual_seed(0))
    returns, seen = pend.visited_states(net, obs, apply=5, steps=20)
    assert seen.shape == (4, 4, 3)
    torch.testing.assert_close(seen[:, 0], obs)  # first query: the start
    torch.testing.assert_close(returns, pend.simulate_episodes(net, obs, apply=5, steps=20))
    th, thdot = pend.obs_to_state(obs.double())  # second query: after the first 5 planned torques
    plan = net(obs).double()
    for k in range(5):
        th, thdot, _ = pend.step(th, thdot, plan[:, k])
    torch.testing.assert_close(seen[:, 1], pend.state_to_obs(th, thdot).float())


def test_reset_states_follow_gymnasium_reset_ranges() -> None:
    th, w = pend.obs_to_state(pend.reset_states(2000, torch.Generator().manual_seed(0)))
    assert float(w.abs().max()) <= 1.0 and float(th.abs().max()) <= math.pi
    assert float(th.abs().max()) > 3.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("order", ["v1", "v0"])
def test_compiled_rollout_matches_the_torch_loop(dtype: torch.dtype, order: str) -> None:
    dyn = pend.PendulumDynamics(order=order)  # type: ignore[arg-type]
    gen = torch.Generator().manual_seed(0)
    x = pend.sample_states(64, gen, max_angle=2 * math.pi, max_speed=8.0).to(dtype)
    y = (torch.rand(3, 64, 25, generator=gen) * 8 - 4).to(dtype)  # torques past +-2: the clip
    fast, ref = pend.rollout(x, y, dyn), pend.rollout_loop(x, y, dyn)
    tol = 1e-6 if dtype == torch.float32 else 1e-12  # relative; float32 sums 25 rewards
    for a, b in zip(fast, ref, strict=True):
        assert a.shape == (3, 64) and a.dtype == dtype
        torch.testing.assert_close(a, b, rtol=tol, atol=tol * float(b.abs().max()))
    assert float(ref[2].abs().max()) == pytest.approx(8.0)  # the speed limit was reached


def test_rollout_keeps_gradients_through_the_torch_path() -> None:
    x = pend.sample_states(5, torch.Generator().manual_seed(1))
    y = torch.zeros(2, 5, 25, requires_grad=True)
    total = pend.rollout(x, y)[0]
    assert total.requires_grad
    total.sum().backward()
    assert y.grad is not None and bool(torch.isfinite(y.grad).all()) and float(y.grad.abs().sum()) > 0
    with torch.no_grad():
        torch.testing.assert_close(pend.rollout(x, y)[0], total.detach(), rtol=1e-6, atol=1e-4)


def test_rollout_value_is_the_base_controllers_closed_loop_return() -> None:
    torch.manual_seed(0)
    base = pend.make_policy()
    obs = pend.sample_states(32, torch.Generator().manual_seed(2))
    th, thdot = pend.obs_to_state(obs)
    value = pend.rollout_value(base, 50)(th.view(4, 8), thdot.view(4, 8))  # any leading shape
    assert value.shape == (4, 8)
    expected = pend.simulate_episodes(base, obs, steps=50).float()
    torch.testing.assert_close(value.reshape(-1), expected, rtol=1e-5, atol=1e-3)
    with pytest.raises(ValueError, match="multiple of apply"):
        pend.rollout_value(base, 52)


def test_fit_value_learns_the_rollout_returns() -> None:
    torch.manual_seed(0)
    base = pend.make_policy()
    value, report = pend.fit_value(base, 25, n_states=4096, fit_steps=300, batch_size=256)
    assert report["heldout_rmse"] < 0.8 * report["target_std"]  # a constant would give the std
    th, thdot = torch.zeros(2, 3), torch.zeros(2, 3)
    assert value(th, thdot).shape == (2, 3)


def test_energy_and_its_deficit_value_hand_values() -> None:
    th = torch.tensor([0.0, math.pi, math.pi / 2, math.pi, -math.pi / 3])
    thdot = torch.tensor([0.0, 0.0, 0.0, 8.0, 2.0])
    # E = thdot^2 / 2 + 15 (cos th - 1): upright rest 0, hanging rest -30, level -15, 32 - 30, 2 - 7.5
    want = torch.tensor([0.0, -30.0, -15.0, 2.0, -5.5])
    torch.testing.assert_close(pend.energy(th, thdot), want, atol=1e-5, rtol=0)
    value = pend.energy_deficit_value()(th.view(1, 5), thdot.view(1, 5))  # any leading shape
    torch.testing.assert_close(value, torch.tensor([[0.0, -30.0, -15.0, 0.0, -5.5]]), atol=1e-5, rtol=0)
    margin = pend.energy_deficit_value(target=3.0)(th, thdot)  # -max(0, 3 - E)
    torch.testing.assert_close(margin, torch.tensor([-3.0, -33.0, -18.0, -1.0, -8.5]), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="finite"):
        pend.energy_deficit_value(target=math.inf)


def test_energy_is_nearly_conserved_unforced_and_pumped_by_torque_along_the_swing() -> None:
    th, thdot = torch.tensor([2.0, -1.0]), torch.tensor([0.5, -1.5])  # slow swings: no speed clipping
    e0, drift = pend.energy(th, thdot), torch.zeros(2)
    for _ in range(200):  # semi-implicit Euler: the error oscillates, it does not grow
        th, thdot, _ = pend.step(th, thdot, torch.zeros(2))
        drift = torch.maximum(drift, (pend.energy(th, thdot) - e0).abs())
    assert drift.max() < 3.0  # a tenth of the hanging-rest energy (-30)
    th, thdot = torch.tensor([math.pi]), torch.tensor([0.5])
    for _ in range(20):  # 2 N m along the swing: E rises by the work done
        th, thdot, _ = pend.step(th, thdot, 2.0 * torch.sign(thdot))
    assert float(pend.energy(th, thdot)) > -30.0 + 6.0  # twice the unforced error bound


def test_critic_adds_the_terminal_value_of_the_end_state() -> None:
    x = pend.state_to_obs(torch.tensor([3.0, -2.0]), torch.tensor([0.0, 1.0]))  # [B=2, 3]
    y = torch.rand(3, 2, 25) * 4 - 2  # [N=3, B, H]
    plain = pend.make_critic()(x, y)
    total, th, thdot = pend.rollout(x, y)
    shaped = pend.make_critic(terminal=pend.energy_deficit_value())(x, y)
    torch.testing.assert_close(shaped, plain - (-pend.energy(th, thdot)).clamp(min=0))


def test_simulate_planner_flies_a_network_as_simulate_episodes_does() -> None:
    torch.manual_seed(0)
    net = pend.make_policy(hidden=(8,), horizon=10).eval()
    x0 = pend.reset_states(12, torch.Generator().manual_seed(3))
    a = pend.simulate_planner(pend.network_planner(net), x0, apply=5, steps=40)
    b = pend.simulate_episodes(net, x0, apply=5, steps=40)
    torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="divide"):
        pend.simulate_planner(pend.network_planner(net), x0, apply=3, steps=40)
