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


def test_chunked_cosine_sweeps_down_before_every_evaluation() -> None:
    at = pend.chunked_cosine(1.0, 0.0, every=4, max_steps=10)
    cos = [0.5 * (1 + math.cos(math.pi * f)) for f in (0.0, 0.25, 0.5, 0.75)]
    assert [at(s) for s in range(4)] == pytest.approx(cos)  # chunk 1: steps 0-3 of a 4-step cosine
    assert [at(s) for s in (4, 6)] == pytest.approx([0.5, 0.5 * (1 + math.cos(0.75 * math.pi))])  # of 8
    assert at(8) == pytest.approx(0.5 * (1 + math.cos(0.8 * math.pi)))  # the last chunk ends at max_steps
    assert pend.chunked_cosine(1e-3, 5e-5, 2000, 40_000)(1999) > 5e-5  # never below lr_final
    with pytest.raises(ValueError, match="every"):
        pend.chunked_cosine(1.0, 0.0, every=0, max_steps=10)


def test_episode_val_score_is_each_networks_mean_simulated_return() -> None:
    torch.manual_seed(0)
    nets = [pend.make_policy(hidden=(8,), horizon=10).eval() for _ in range(2)]
    x0 = pend.reset_states(6, torch.Generator().manual_seed(1))
    scores = pend.episode_val_score(x0, apply=5)(nets)
    assert scores == [float(pend.simulate_episodes(n, x0, apply=5).mean()) for n in nets]
    assert scores[0] != scores[1]


def test_task_builds_sampler_critic_network_and_evaluation() -> None:
    t = pend.task(hidden=(8,), horizon=25)
    x = t.inputs(32, 0)
    torch.testing.assert_close(x, pend.sample_states(32, torch.Generator().manual_seed(0)))
    net = t.make_network()
    y = torch.stack([net(x), net(x) * 0.5]).detach()  # [N=2, B, 25]
    assert y.shape == (2, 32, 25) and float(y.abs().max()) <= 2.0
    torch.testing.assert_close(t.critic(x, y), pend.make_critic()(x, y))
    total, th, thdot = pend.rollout(x, y)
    shaped = pend.task(hidden=(8,), terminal_weight=100.0).critic(x, y)
    torch.testing.assert_close(shaped, total - 100.0 * (-pend.energy(th, thdot)).clamp(min=0))
    assert t.evaluate is not None and t.paper == pend.PAPER_100 and t.name == "pendulum"
    got = pend.task(hidden=(8,), episodes=2, eval_seed=7).evaluate(net)  # type: ignore[misc]
    want = pend.run_episodes(pend.network_planner(net), [7, 8], apply=5)[0]
    assert got == pend.summarize(want)
    with pytest.raises(ValueError, match="terminal_weight"):
        pend.task(terminal_weight=-1.0)
