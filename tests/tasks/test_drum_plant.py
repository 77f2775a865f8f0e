"""Hand-worked cases of the drumstick plant (1 ms semi-implicit Euler, tau = 20 ms)."""

import dataclasses
import math

import pytest
import torch

from cntrain.tasks.drum_plant import DrumConfig, PlantParams, StickState, commands_to_ms, simulate

CFG = DrumConfig()
A = 0.001 / 0.020  # dt / tau = 0.05: omega moves 5 % of the way to u each ms


def _run(phi: float, omega: float, u: float, steps: int) -> tuple[torch.Tensor, ...]:
    trace = simulate(StickState(torch.tensor([phi]), torch.tensor([omega]), torch.zeros(1, 0)),
                     torch.full((1, steps), u), CFG)
    return trace.phi[0], trace.omega[0], trace.loudness[0]


def test_strike_from_rest_at_the_top() -> None:
    # u = -30 from rest at phi = 1: omega_k = -30 (1 - 0.95^k), phi_k = 1 - 0.03 (k - 19 (1 - 0.95^k)).
    # phi_50 = 1 - 0.03 * 32.46 > 0 and phi_51 = 1 - 0.03 * 33.39 < 0: contact on the 51st step (t = 50).
    phi, omega, loud = _run(1.0, 0.0, -30.0, 60)
    k = 50
    expected_phi = 1 - 0.03 * (k - 19 * (1 - 0.95**k))
    assert phi[k - 1].item() == pytest.approx(expected_phi, abs=1e-5)
    assert loud.nonzero().flatten().tolist()[0] == 50
    v = 30 * (1 - 0.95**51)  # 27.807
    assert loud[50].item() == pytest.approx(v, rel=1e-4)
    assert phi[50].item() == 0.0


def test_rebound_leaves_at_restitution_times_impact_speed() -> None:
    phi, omega, loud = _run(1.0, 0.0, -30.0, 52)
    v = loud[50].item()
    assert omega[50].item() == pytest.approx(0.6 * v, rel=1e-5)
    # next step: the motor pulls omega 5 % toward -30, the stick still rises
    w = 0.6 * v + A * (-30 - 0.6 * v)
    assert omega[51].item() == pytest.approx(w, rel=1e-5)
    assert phi[51].item() == pytest.approx(0.001 * w, rel=1e-4)


def test_upper_stop_clamps_and_stops_upward_motion() -> None:
    # From rest at 0.99 with u = +30: rise 0.03 (k - 19 (1 - 0.95^k)) = 0.0087 after 3 steps, 0.0143 after 4.
    phi, omega, loud = _run(0.99, 0.0, 30.0, 10)
    assert phi[2].item() == pytest.approx(0.99 + 0.03 * (3 - 19 * (1 - 0.95**3)), abs=1e-6)
    assert (phi[:3] < 1.0).all()
    assert (phi[3:] == 1.0).all() and (omega[3:] == 0.0).all()
    assert not loud.any()


def test_contact_too_slow_to_sound_still_rebounds() -> None:
    # omega = -2 + 0.05 * 2 = -1.9, phi = 0.001 - 0.0019 < 0: contact at 1.9 rad/s < 3 -> no onset
    phi, omega, loud = _run(0.001, -2.0, 0.0, 1)
    assert loud.item() == 0.0 and phi.item() == 0.0
    assert omega.item() == pytest.approx(0.6 * 1.9, rel=1e-5)


def test_contact_at_threshold_speed_sounds() -> None:
    phi, omega, loud = _run(0.001, -3.2, 0.0, 1)  # impact at 3.2 - 0.16 = 3.04 rad/s
    assert loud.item() == pytest.approx(3.04, rel=1e-5)


def test_commands_are_held_and_clipped() -> None:
    u = torch.tensor([[1.0, 50.0]])
    assert commands_to_ms(u, CFG).tolist() == [[1.0] * 5 + [50.0] * 5]
    _, omega, _ = _run(0.5, 30.0, 50.0, 3)  # clipped to 30: omega stays 30
    assert torch.allclose(omega, torch.full((3,), 30.0))


def test_state_carries_over_between_windows() -> None:
    g = torch.Generator().manual_seed(0)
    u = (torch.rand(4, 400, generator=g) * 2 - 1) * 30
    start = StickState(torch.rand(4, generator=g), torch.zeros(4), torch.zeros(4, 0))
    whole = simulate(start, u, CFG)
    first = simulate(start, u[:, :200], CFG)
    second = simulate(first.state, u[:, 200:], CFG)
    assert torch.equal(torch.cat([first.loudness, second.loudness], -1), whole.loudness)
    assert torch.equal(second.state.phi, whole.state.phi)


def test_actuation_delay_shifts_commands_and_keeps_them_pending() -> None:
    delayed = dataclasses.replace(CFG.plant, delay_ms=2)
    g = torch.Generator().manual_seed(1)
    u = (torch.rand(3, 100, generator=g) * 2 - 1) * 30
    start = StickState(torch.full((3,), 0.5), torch.zeros(3), torch.zeros(3, 2))
    out = simulate(start, u, CFG, delayed)
    ref = simulate(StickState(torch.full((3,), 0.5), torch.zeros(3), torch.zeros(3, 0)),
                   torch.cat([torch.zeros(3, 2), u[:, :-2]], -1), CFG)
    assert torch.equal(out.phi, ref.phi)
    assert torch.equal(out.state.pending, u[:, -2:])
    with pytest.raises(ValueError, match="pending"):
        simulate(StickState.rest(3), u, CFG, delayed)


def test_batch_rows_are_independent() -> None:
    u = torch.stack([torch.full((80,), -30.0), torch.full((80,), 10.0)])
    both = simulate(StickState(torch.tensor([1.0, 0.2]), torch.zeros(2), torch.zeros(2, 0)), u, CFG)
    alone = simulate(StickState(torch.tensor([0.2]), torch.zeros(1), torch.zeros(1, 0)), u[1:], CFG)
    assert torch.equal(both.phi[1:], alone.phi)
    assert both.onsets[0].any() and not both.onsets[1].any()


def test_config_shapes_match_the_spec() -> None:
    assert (CFG.n_commands, CFG.n_bins, CFG.n_lookahead_bins, CFG.n_inputs) == (40, 20, 10, 32)
    assert CFG.plant == PlantParams(0.020, 0.6, 30.0, 0) and math.isclose(CFG.phi_max, 1.0)
