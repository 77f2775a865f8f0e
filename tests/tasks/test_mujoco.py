"""The MuJoCo critic (cntrain.tasks.mujoco) and gymnasium's Reacher-v5 on it (tasks.mujoco_reacher)."""

import pickle

import numpy as np
import pytest
import torch

mujoco = pytest.importorskip("mujoco")
gym = pytest.importorskip("gymnasium")

from cntrain.tasks import mujoco as mjc  # noqa: E402
from cntrain.tasks import mujoco_reacher as reacher  # noqa: E402

SLIDER = """<mujoco><option timestep="0.02"/><worldbody><body><joint name="x" type="slide" axis="1 0 0"
damping="0.5"/><geom type="sphere" size="0.1" mass="2"/></body></worldbody><actuator>
<motor joint="x" ctrllimited="true" ctrlrange="-0.5 2" gear="3"/></actuator></mujoco>"""


@pytest.fixture(scope="module")
def env() -> gym.Env:
    e = gym.make(reacher.ENV_ID)
    e.reset(seed=0)
    return e


def test_critic_matches_gymnasium_stepping(env: gym.Env) -> None:
    """States bit for bit, rewards and observations to 1e-5 over random states and controls."""
    base = env.unwrapped
    critic = reacher.make_critic(4, model=base.model)
    states = reacher.sample_states(12, torch.Generator().manual_seed(3))
    controls = np.random.default_rng(1).uniform(-1, 1, (12, 4, 2))
    ours = critic.rollout(states, controls)
    rewards = reacher.reward(ours, controls)
    for i in range(12):
        base.set_state(states[i, 1:5], states[i, 5:9])
        obs0 = base._get_obs()
        np.testing.assert_allclose(reacher.observe(states[i]), obs0, atol=1e-5)
        np.testing.assert_allclose(reacher.state_from_obs(obs0[None])[0, 1:], states[i, 1:], atol=1e-12)
        for k in range(4):
            obs, r, *_ = base.step(controls[i, k])
            np.testing.assert_array_equal(mjc.get_state(base.model, base.data)[1:], ours[i, k, 1:])
            assert abs(r - rewards[i, k]) < 1e-5
            np.testing.assert_allclose(reacher.observe(ours[i, k]), obs, atol=1e-5)
    x = torch.as_tensor(reacher.observe(states))
    y = torch.as_tensor(controls.reshape(1, 12, 8))
    np.testing.assert_allclose(critic(x, y)[0].numpy(), rewards.sum(1), atol=1e-9)


def test_any_mjcf_model_against_mj_step() -> None:
    """A model of our own, full physics states as inputs (no state_of): the critic is mj_step's return."""
    model = mujoco.MjModel.from_xml_string(SLIDER)

    def reward(states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        return -np.abs(states[..., 1] - 1.0) - 0.1 * controls[..., 0] ** 2

    critic = mjc.MujocoCritic(model, reward, horizon=3, frame_skip=2)
    data = mujoco.MjData(model)
    data.qpos[0], data.qvel[0] = 0.3, -0.2
    s0 = mjc.get_state(model, data)
    plan = np.array([[0.4, -0.5, 1.7]])
    expected = 0.0
    for u in plan[0]:
        data.ctrl[0] = u
        mujoco.mj_step(model, data, nstep=2)
        expected += -abs(data.qpos[0] - 1.0) - 0.1 * u**2
    got = critic(torch.as_tensor(s0[None]), torch.as_tensor(plan[None]))
    assert got.shape == (1, 1) and got.dtype == torch.float64
    assert abs(float(got) - expected) < 1e-12


def test_bounded_outputs_within_ctrlrange() -> None:
    model = mujoco.MjModel.from_xml_string(SLIDER)
    low, high = mjc.ctrl_bounds(model)
    assert low.tolist() == [-0.5] and high.tolist() == [2.0]
    torch.manual_seed(0)
    net = mjc.make_policy(3, (16,), 5, low, high)
    for p in net.parameters():
        p.data.mul_(50.0)  # saturate the tanh
    y = net(torch.randn(256, 3) * 10)
    assert y.shape == (256, 5) and y.min() >= -0.5 and y.max() <= 2.0
    assert y.min() < -0.49 and y.max() > 1.99  # both ends reached: the range is the actuator's
    with pytest.raises(ValueError, match="ctrlrange"):
        unlimited = SLIDER.replace('ctrllimited="true"', 'ctrllimited="false"')
        mjc.ctrl_bounds(mujoco.MjModel.from_xml_string(unlimited))


def test_rollouts_are_deterministic() -> None:
    """The same scores twice, on one thread or two, and whatever else shares the batch."""
    states = reacher.sample_states(40, torch.Generator().manual_seed(0))
    plans = np.random.default_rng(0).uniform(-1, 1, (40, 12))
    one = reacher.make_critic(6, nthread=1)
    two = reacher.make_critic(6, nthread=2)
    a = one.scores(states, plans)
    np.testing.assert_array_equal(a, one.scores(states, plans))
    np.testing.assert_array_equal(a, two.scores(states, plans))
    np.testing.assert_array_equal(a[5:9], one.scores(states[5:9], plans[5:9]))
    copy = pickle.loads(pickle.dumps(two))  # no thread pool travels; it is rebuilt
    np.testing.assert_array_equal(a, copy.scores(states, plans))


def test_critic_rejects_bad_shapes() -> None:
    critic = reacher.make_critic(3)
    x = torch.zeros(4, 10)
    with pytest.raises(ValueError, match="horizon 3"):
        critic(x, torch.zeros(2, 4, 5))
    with pytest.raises(ValueError, match="states0"):
        critic.rollout(np.zeros((4, 8)), np.zeros((4, 3, 2)))
    with pytest.raises(ValueError, match="horizon"):
        reacher.make_critic(0)


def test_terminal_value_adds_end_distance() -> None:
    states = reacher.sample_states(6, torch.Generator().manual_seed(2))
    plans = np.random.default_rng(2).uniform(-1, 1, (6, 4))
    plain, valued = reacher.make_critic(2), reacher.make_critic(2, terminal_weight=5.0)
    end = plain.rollout(states, plans.reshape(6, 2, 2))[:, -1]
    dist = np.linalg.norm(reacher.fingertip(end[:, 1:5]) - end[:, 3:5], axis=-1)
    np.testing.assert_allclose(valued.scores(states, plans), plain.scores(states, plans) - 5.0 * dist)


def test_sampler_is_seeded_and_in_range() -> None:
    s = reacher.sample_states(2000, torch.Generator().manual_seed(7), reset_fraction=0.5, speed=4.0)
    np.testing.assert_array_equal(s, reacher.sample_states(2000, torch.Generator().manual_seed(7), 0.5, 4.0))
    assert (np.linalg.norm(s[:, 3:5], axis=1) < 0.2).all() and (s[:, 7:] == 0).all()
    assert np.abs(s[:, 2]).max() <= 3.0 and np.abs(s[:, 5:7]).max() <= 4.0
    reset_like = (np.abs(s[:, 1:3]) <= 0.1).all(1) & (np.abs(s[:, 5:7]) <= 0.005).all(1)
    assert 0.4 < reset_like.mean() < 0.6
    x = reacher.sampler()(8, torch.Generator().manual_seed(0))
    assert x.shape == (8, 10) and x.dtype == torch.float32


def test_simulated_episodes_match_gymnasium() -> None:
    seeds = range(100, 104)
    w = np.random.default_rng(0).normal(size=(10, 8)) * 0.3

    def planner(obs: np.ndarray, t: int) -> np.ndarray:
        return np.tanh(obs @ w)

    real = reacher.run_episodes(planner, seeds, apply=3)
    sim = reacher.simulate_episodes(reacher.make_critic(4), planner, reacher.reset_states(seeds), apply=3)
    np.testing.assert_allclose(sim, real, rtol=1e-3)


def test_cem_planner_beats_doing_nothing() -> None:
    """The mean (at first: no control) is among CEM's candidates, so it never does worse; with the
    terminal value moving pays, and it does better."""
    critic = reacher.make_critic(5, terminal_weight=10.0)
    states = reacher.sample_states(6, torch.Generator().manual_seed(4), reset_fraction=1.0)
    obs = reacher.observe(states)
    cem = mjc.CEMPlanner(critic, population=32, elites=4, iterations=3, seed=0, init_std=0.15)
    plans = cem(obs, 0)
    assert plans.shape == (6, 10) and np.abs(plans).max() <= 1.0
    gain = critic.scores(states, plans) - critic.scores(states, np.zeros((6, 10)))
    assert (gain >= 0).all() and (gain > 0.01).sum() >= 4
    np.testing.assert_array_equal(plans, mjc.CEMPlanner(critic, 32, 4, 3, 0, 0.15)(obs, 0))


def test_bench_physics_reports_rates() -> None:
    out = mjc.bench_physics(batch=4, horizon=3, threads=(1, 2), repeats=1, env_steps=10)
    for key in ("rollout_steps_per_s_1thread", "rollout_steps_per_s_2thread", "gym_steps_per_s",
                "speedup_1thread", "speedup_2thread"):
        assert out[key] > 0
    assert out["frame_skip"] == 2
    with pytest.raises(ValueError, match="threads"):
        mjc.bench_physics(threads=())
