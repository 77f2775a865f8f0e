"""The drum task's fast paths against their references: the compiled plant kernel against
the torch loop, the cropped convolutional policy against full same-padded convolutions,
the critic's kernels (subnormal tails flushed) against the exact ones, and the compiled
stroke controller against its torch version."""

import dataclasses

import pytest
import torch

from cntrain.baselines.stroke import StrokeController
from cntrain.tasks import drum, drum_critic
from cntrain.tasks.drum_material import StrokeModel, random_rhythms, to_grid
from cntrain.tasks.drum_plant import DrumConfig, StickState, simulate, simulate_loop

CFG = DrumConfig()


def _random_case(m: int, steps: int, delay: int, seed: int) -> tuple[StickState, torch.Tensor]:
    """Sticks anywhere in [-0.05, 1.05] rad (below 0 and above the stop too) at +-30 rad/s,
    commands held 5 ms and drawn from +-35 rad/s (beyond the limit, so clipping acts)."""
    g = torch.Generator().manual_seed(seed)
    state = StickState(torch.rand(m, generator=g) * 1.1 - 0.05, (torch.rand(m, generator=g) * 2 - 1) * 30,
                       (torch.rand(m, delay, generator=g) * 2 - 1) * 30)
    u = ((torch.rand(m, -(-steps // CFG.hold_ms), generator=g) * 2 - 1) * 35)
    return state, u.repeat_interleave(CFG.hold_ms, -1)[:, :steps]


@pytest.mark.parametrize("delay", [0, 2])
def test_kernel_matches_the_reference_loop(delay: int) -> None:
    params = dataclasses.replace(CFG.plant, delay_ms=delay)
    state, u = _random_case(512, 250, delay, seed=delay)
    fast, ref = simulate(state, u, CFG, params), simulate_loop(state, u, CFG, params)
    # the case covers every event: onsets, silent contacts (rebounds) and the upper stop
    silent_contacts = (ref.phi == 0) & ~ref.onsets
    assert ref.onsets.sum() > 100 and silent_contacts.sum() > 100 and (ref.phi == 1.0).sum() > 100
    assert torch.equal(fast.onsets, ref.onsets)
    for name in ("phi", "omega", "loudness"):
        assert torch.allclose(getattr(fast, name), getattr(ref, name), rtol=0, atol=1e-5), name
    assert torch.allclose(fast.state.phi, ref.state.phi, atol=1e-5)
    assert torch.allclose(fast.state.omega, ref.state.omega, atol=1e-5)
    assert torch.equal(fast.state.pending, ref.state.pending)


def test_kernel_carries_state_like_the_loop_across_windows() -> None:
    state, u = _random_case(64, 1000, 0, seed=7)
    fast, ref = state, state
    for w in range(5):
        part = u[:, 200 * w : 200 * (w + 1)]
        f, r = simulate(fast, part, CFG), simulate_loop(ref, part, CFG)
        assert torch.equal(f.onsets, r.onsets)
        fast, ref = f.state, r.state
    assert torch.allclose(fast.phi, ref.phi, atol=1e-5) and torch.allclose(fast.omega, ref.omega, atol=1e-5)


def test_gradient_or_float64_takes_the_reference_loop() -> None:
    state, u = _random_case(8, 40, 0, seed=3)
    u64 = u.double().requires_grad_()
    st64 = StickState(state.phi.double(), state.omega.double(), state.pending.double())
    out = simulate(st64, u64, CFG)
    out.phi.sum().backward()  # only the torch loop is differentiable
    assert u64.grad is not None
    empty = simulate(state, u[:, :0], CFG)
    assert empty.phi.shape == (8, 0) and torch.equal(empty.state.phi, state.phi.clamp(min=0.0))


@pytest.mark.parametrize("channels, kernel", [((48, 48), 9), ((8,), 9), ((16, 16, 16), 5), ((4,), 3)])
def test_cropped_conv_policy_equals_full_convolutions(channels: tuple[int, ...], kernel: int) -> None:
    torch.manual_seed(0)
    net = drum.ConvPolicy(CFG, channels, kernel)
    x = torch.randn(16, 32)
    bins = x[..., 2:]
    phi, omega = x[..., :1].expand_as(bins), x[..., 1:2].expand_as(bins)
    decay = net.decay
    seq = torch.stack([bins, phi, omega, phi * decay, omega * decay], -2)  # all 30 bins
    full = CFG.command_scale * torch.tanh(net.body(seq).transpose(-1, -2).flatten(-2)[..., : CFG.n_commands])
    assert torch.allclose(net(x), full, atol=1e-5)


def test_critic_kernels_only_lose_subnormal_tails() -> None:
    for sigma in (3.0, 20.0):
        bumps, smooth = drum_critic._kernels(25, CFG.bin_ms, 250, sigma)
        t = torch.arange(250, dtype=torch.float32)
        unflushed = torch.exp(-((t[:, None] - t[None, :]) ** 2) / (2 * sigma**2))
        tiny = torch.finfo(torch.float32).tiny
        assert torch.equal(smooth[unflushed >= tiny], unflushed[unflushed >= tiny])
        assert (smooth[unflushed < tiny] == 0).all()
        assert bumps.min() == 0 or bumps[bumps > 0].min() >= torch.finfo(torch.float32).tiny
    g = torch.Generator().manual_seed(0)
    faint = torch.rand(6, 250, generator=g) * 1e-9
    _, smooth = drum_critic._kernels(25, CFG.bin_ms, 250, 3.0)
    exact = (faint.double() @ smooth.double()).float()
    assert torch.allclose(drum_critic._smooth(faint, smooth), exact, rtol=1e-6)


def test_compiled_stroke_controller_equals_its_reference() -> None:
    ctl = StrokeController(CFG)
    g = torch.Generator().manual_seed(0)
    x = torch.zeros(2000, 32)
    x[:, 0] = torch.rand(2000, generator=g) * 1.1 - 0.05
    x[:, 1] = torch.rand(2000, generator=g) * 2 - 1
    x[:, 2:] = (torch.rand(2000, 30, generator=g) < 0.15).float()
    x[:82, 0] = torch.linspace(0, 1, 41).repeat(2)  # on the table's grid: zero weights meet inf entries
    assert torch.equal(ctl(x), ctl.reference(x))


def test_compiled_stroke_controller_plays_like_its_reference_on_a_mismatched_plant() -> None:
    rhythms = random_rhythms(4, CFG, seed=5, model=StrokeModel(duration_ms=4000))[0]
    grid = to_grid(rhythms, 4000)
    plant = dataclasses.replace(CFG.plant, tau_s=0.023, restitution=0.5, u_max=27.0, delay_ms=2)
    ctl = StrokeController(CFG)
    fast, ref = drum.play(ctl, grid, CFG, plant), drum.play(ctl.reference, grid, CFG, plant)
    assert torch.equal(fast.inputs, ref.inputs) and torch.equal(fast.loudness, ref.loudness)
