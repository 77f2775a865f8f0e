"""Scores, inputs and playback of the drum task."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from cntrain.tasks import drum
from cntrain.tasks.drum_material import (
    RhythmFileError,
    StrokeModel,
    metric_patterns,
    random_rhythms,
    read_rhythm_file,
    to_grid,
    training_windows,
)
from cntrain.tasks.drum_plant import DrumConfig, StickState, commands_to_ms, simulate

CFG = DrumConfig()

# -- the strict evaluation metric (paper: 10 ms bins) -------------------------------------


def test_strict_empty_and_one_empty() -> None:
    assert drum.strict_cosine([], [], 1000) == 1.0
    assert drum.strict_cosine([15.0], [], 1000) == 0.0
    assert drum.strict_cosine([], [15.0], 1000) == 0.0


def test_strict_exact_hit_and_one_ms_outside_the_bin() -> None:
    assert drum.strict_cosine([15.0], [15.0], 1000) == 1.0
    assert drum.strict_cosine([15.0], [10.0], 1000) == 1.0  # first ms of the bin [10, 20)
    assert drum.strict_cosine([15.0], [19.0], 1000) == 1.0  # last ms
    assert drum.strict_cosine([15.0], [20.0], 1000) == 0.0  # 1 ms outside: wrong, however close
    assert drum.strict_cosine([15.0], [9.0], 1000) == 0.0


def test_strict_counts_produced_onsets() -> None:
    assert drum.strict_cosine([15.0, 45.0], [15.0], 1000) == pytest.approx(1 / math.sqrt(2))
    # two strikes in one target bin: counts (2, 1) against (1, 1)
    assert drum.strict_cosine([15.0, 45.0], [12.0, 17.0, 45.0], 1000) == pytest.approx(3 / math.sqrt(10))


def test_onset_breakdown_hand_worked() -> None:
    # 10 bins; targets in bins 0, 2, 4, 8.  Onsets: 3 (hit bin 0), 8 (extra in bin 0),
    # 19 (bin 1, just before the missed bin 2: early), 50 (bin 5, just after the missed
    # bin 4: late), 66 (bin 6: stray, no missed neighbour), 81 (hit bin 8).
    b = drum.onset_breakdown([5, 25, 47, 83], [3, 8, 19, 50, 66, 81], 100)
    assert {k: v for k, v in b.items() if k != "phase"} == {
        "targets": 4, "produced": 6, "hit": 2, "missed": 2, "extra": 1, "stray": 3, "early": 1, "late": 1}
    assert b["phase"] == [1, 1, 0, 1, 0, 0, 1, 0, 1, 1]
    empty = drum.onset_breakdown([], [], 100)
    assert empty["targets"] == empty["produced"] == 0 and empty["phase"] == [0] * 10


def test_timing_error_matches_nearest_within_tolerance() -> None:
    assert drum.timing_error_ms([100.0, 200.0], [103.0, 199.0]) == (2.0, 2)
    err, n = drum.timing_error_ms([100.0], [120.0])
    assert n == 0 and math.isnan(err)
    assert drum.timing_error_ms([100.0, 104.0], [101.0]) == (1.0, 1)  # each produced onset used once


# -- training critic ---------------------------------------------------------------------

def _window(bins: list[int], phi: float = 1.0) -> torch.Tensor:
    b = torch.zeros(30)
    b[bins] = 1.0
    state = StickState(torch.tensor([phi]), torch.zeros(1), torch.zeros(1, 0))
    return drum.window_inputs(state, b[None], CFG)


def test_train_cosine_empty_conventions() -> None:
    none, one = torch.zeros(1, 20), torch.zeros(1, 20)
    one[0, 3] = 1
    silent, strike = torch.zeros(1, 200), torch.zeros(1, 200)
    strike[0, 35] = 1
    assert drum.train_cosine(none, silent, CFG, 3.0).item() == 1.0
    assert drum.train_cosine(one, silent, CFG, 3.0).item() == 0.0
    assert drum.train_cosine(none, strike, CFG, 3.0).item() == 0.0
    assert drum.train_cosine(one, strike, CFG, 3.0).item() > 0.95  # 0.5 ms from the bin centre 34.5


def test_train_cosine_is_smooth_where_the_strict_metric_is_not() -> None:
    target = torch.zeros(1, 20)
    target[0, 3] = 1  # bin [30, 40), centre 34.5
    inside, outside = torch.zeros(1, 200), torch.zeros(1, 200)
    inside[0, 39] = 1  # last ms of the bin
    outside[0, 40] = 1  # 1 ms outside
    a = drum.train_cosine(target, inside, CFG, 3.0).item()
    b = drum.train_cosine(target, outside, CFG, 3.0).item()
    # bumps 4.5 and 5.5 ms apart: cosine exp(-d^2 / (4 sigma^2))
    assert a == pytest.approx(math.exp(-(4.5**2) / 36), abs=2e-3)
    assert b == pytest.approx(math.exp(-(5.5**2) / 36), abs=2e-3)
    assert drum.strict_cosine([35.0], [39.0], 200) == 1.0 and drum.strict_cosine([35.0], [40.0], 200) == 0.0


def test_train_cosine_aim_moves_the_target_bump() -> None:
    target = torch.zeros(1, 20)
    target[0, 3] = 1  # bin [30, 40), centre 34.5; aimed 2 ms earlier: 32.5
    at_32, at_36 = torch.zeros(1, 200), torch.zeros(1, 200)
    at_32[0, 32], at_36[0, 36] = 1, 1
    aimed = [drum.train_cosine(target, p, CFG, 3.0, aim_ms=-2.0).item() for p in (at_32, at_36)]
    # 0.5 and 3.5 ms from the aimed bump: exp(-d^2 / (4 sigma^2))
    assert aimed[0] == pytest.approx(math.exp(-(0.5**2) / 36), abs=2e-3)
    assert aimed[1] == pytest.approx(math.exp(-(3.5**2) / 36), abs=2e-3)
    # without the aim the two are 2.5 and 1.5 ms from the centre, so the later strike ranks first
    centred = [drum.train_cosine(target, p, CFG, 3.0).item() for p in (at_32, at_36)]
    assert centred[1] > centred[0]


def test_critic_with_aim_prefers_early_strikes_and_rejects_aims_outside_the_bin() -> None:
    # full-speed down strokes from rest at the top, started 0 and 5 ms into the window: onsets
    # at 50 and 55 ms, ms 0 and ms 5 of the target bin 5 (centre 54.5)
    early = torch.cat([torch.full((10,), -30.0), torch.full((30,), 30.0)])
    late = torch.cat([torch.zeros(1), torch.full((10,), -30.0), torch.full((29,), 30.0)])
    x, y = _window([5]), torch.stack([early, late])[:, None]  # y: [N=2, B=1, 40]
    centre = drum.make_critic(CFG)(x, y)[:, 0]
    aimed = drum.make_critic(CFG, aim_ms=-3.0)(x, y)[:, 0]  # bump at 51.5 ms
    assert centre[1] > centre[0] and aimed[0] > aimed[1]
    with pytest.raises(ValueError, match="aim_ms must lie inside the bin"):
        drum.make_critic(CFG, aim_ms=5.0)


def test_critic_scores_a_strike_on_time_above_one_a_bin_or_two_off() -> None:
    # full-speed down stroke from rest at the top sounds at t = 50 ms (bin 5), then lift
    y = torch.cat([torch.full((1, 1, 10), -30.0), torch.full((1, 1, 30), 30.0)], -1)
    on_time, one_off, two_off = (drum.make_critic(CFG)(_window([b]), y).item() for b in (5, 6, 7))
    # the 3 ms onset cosine is lost a bin off (bumps at the bin centre, 54.5 ms); the 20 ms one fades
    assert on_time - one_off > 0.9 and one_off > two_off


def test_critic_ranks_silent_networks_that_onset_cosines_tie() -> None:
    x = _window([8], phi=0.3)
    still = torch.zeros(40)
    creep = torch.full((40,), -2.0)  # drifts down slowly: silent contact, but closer to a strike
    y = torch.stack([still, creep])[:, None]  # [N=2, B=1, 40]
    state = StickState(torch.full((2,), 0.3), torch.zeros(2), torch.zeros(2, 0))
    trace = simulate(state, commands_to_ms(y[:, 0], CFG), CFG)
    assert not trace.onsets.any()  # neither sounds: every onset cosine ties them at 0
    onsets = trace.onsets.float()
    assert drum.train_cosine(x[:, 2:22].expand(2, 20), onsets, CFG, 3.0).tolist() == [0.0, 0.0]
    dense = drum.make_critic(CFG)(x, y)  # the soft strike train tells them apart
    assert dense[1].item() > dense[0].item()


def test_train_cosine_floor_scores_a_faint_train_by_its_amplitude() -> None:
    target = torch.zeros(1, 20)
    target[0, 3] = 1  # bin centre 34.5 ms
    strike = torch.zeros(1, 200)
    strike[0, 35] = 1
    full = drum.train_cosine(target, strike, CFG, 3.0, floor=0.5).item()
    assert full == pytest.approx(drum.train_cosine(target, strike, CFG, 3.0).item())  # above the floor
    # a tenth of the strike: its norm is under half the target's, so it scores 0.1 / 0.5 of it
    assert drum.train_cosine(target, 0.1 * strike, CFG, 3.0, floor=0.5).item() == pytest.approx(0.2 * full)


def test_rebounds_hand_worked() -> None:
    onsets = torch.zeros(3, 100)
    onsets[0, [10, 25, 31, 80]] = 1  # 25 is 15 ms after 10, 31 is 6 after 25, 80 is alone
    onsets[1, [0, 20, 41]] = 1  # exactly 20 ms apart, then 21
    assert drum.rebounds(onsets, 20).tolist() == [2.0, 1.0, 0.0]
    assert drum.rebounds(onsets, 6).tolist() == [1.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="rebound_penalty"):
        drum.make_critic(CFG, rebound_penalty=-1.0)
    with pytest.raises(ValueError, match="rebound_ms"):
        drum.rebounds(onsets, 0)


def test_rebound_penalty_costs_each_sounding_rebound() -> None:
    # a full-speed strike from the top, then full speed down again at once: a second onset
    x = _window([5])
    y = torch.full((2, 1, 40), 30.0)
    y[:, :, :10] = -30.0
    y[1, :, 10:14] = -30.0  # network 2 keeps pressing: the stick comes back and strikes again
    base = drum.make_critic(CFG)(x, y)
    cost = drum.make_critic(CFG, rebound_penalty=2.0)(x, y)
    assert cost[0].item() == base[0].item()  # one clean strike: no cost
    assert cost[1].item() == pytest.approx(base[1].item() - 2.0)


def _random_windows(b: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    bins = (torch.rand(b, 30, generator=g) < 0.15).float()
    state = StickState(torch.rand(b, generator=g), torch.zeros(b), torch.zeros(b, 0))
    y = 30 * (2 * torch.rand(3, b, 40, generator=g) - 1)
    return drum.window_inputs(state, bins, CFG), y


def test_height_penalty_costs_the_mean_height_above_the_free_height() -> None:
    # a stick held still at 0.5 rad (zero commands) and one at rest on the head
    x = torch.cat([_window([], phi=0.5), _window([], phi=0.0)])
    y = torch.zeros(3, 2, 40)
    base = drum.make_critic(CFG)(x, y)
    above = drum.make_critic(CFG, height_penalty=2.0)(x, y)  # only the 0.3 rad above HEIGHT_FREE = 0.2
    torch.testing.assert_close(base - above, torch.tensor([[0.6, 0.0]]).expand(3, 2))


def test_corners_are_the_box_ends_and_the_critic_averages_the_three_plants() -> None:
    box = drum.PlantCorners(0.2, 2)
    slow, fast = box.plants(CFG.plant)
    p = CFG.plant
    assert (slow.tau_s, slow.restitution, slow.u_max, slow.delay_ms) == pytest.approx(
        (1.2 * p.tau_s, 0.8 * p.restitution, 0.8 * p.u_max, 2))
    assert (fast.tau_s, fast.restitution, fast.u_max, fast.delay_ms) == pytest.approx(
        (0.8 * p.tau_s, 1.2 * p.restitution, 1.2 * p.u_max, 0))
    x, y = _random_windows(16)
    each = [drum.make_critic(dataclasses.replace(CFG, plant=q))(x, y) for q in (p, slow, fast)]
    mean = drum.make_critic(CFG, corners=box)(x, y)
    torch.testing.assert_close(mean, sum(each) / 3)
    assert not torch.allclose(each[0], each[1])  # the corners do change the scores
    with pytest.raises(ValueError, match="corner spread"):
        drum.PlantCorners(1.0)


def test_corners_rank_a_stroke_that_is_late_on_the_slow_plant_below_one_that_is_not() -> None:
    # target in the bin at 50-59 ms; both strokes land on ms 0-9 of it on the nominal plant,
    # but the full stroke from the top lands ~15 ms late on the slow corner, a low one ~5 ms
    both = torch.cat([_window([5]), _window([5], phi=0.1)])
    y = torch.zeros(1, 2, 40)
    y[0, 0, :] = -30.0  # from the top at once: lands at 50 ms
    y[0, 1, 8:] = -30.0  # from 0.1 rad after 40 ms: lands at 40 + 12 = 52 ms
    nominal = drum.make_critic(CFG)(both, y)[0]
    robust = drum.make_critic(CFG, corners=drum.PlantCorners(0.2, 2))(both, y)[0]
    assert nominal[0] > 0 and nominal[1] > 0
    assert robust[1] - robust[0] > nominal[1] - nominal[0]


# -- inputs and playback -----------------------------------------------------------------

def test_window_inputs_layout() -> None:
    x = _window([0, 19, 29], phi=0.5)
    assert x.shape == (1, 32)
    assert x[0, 0].item() == 0.5 and x[0, 1].item() == 0.0
    assert x[0, 2].item() == 1 and x[0, 21].item() == 1 and x[0, 31].item() == 1 and x[0, 2:].sum() == 3


def test_play_queries_every_window_with_state_and_lookahead() -> None:
    seen: list[torch.Tensor] = []

    def policy(x: torch.Tensor) -> torch.Tensor:
        seen.append(x.clone())
        return torch.full((x.shape[0], 40), -30.0 if len(seen) == 1 else 0.0)

    targets = torch.zeros(1, 600)
    targets[0, 250] = 1  # bin 25 = bin 5 of window 2, inside window 1's look-ahead
    pb = drum.play(policy, targets, CFG, start_phi=1.0)
    assert len(seen) == 3 and pb.phi.shape == (1, 600)
    assert seen[0][0, 2 + 25].item() == 1  # look-ahead of window 1
    assert seen[1][0, 2 + 5].item() == 1
    assert seen[1][0, 0].item() == pytest.approx(pb.phi[0, 199].item())  # the state carried over
    assert pb.onset_times(0)[0] == 50.0
    with pytest.raises(ValueError, match="multiple"):
        drum.play(policy, torch.zeros(1, 250), CFG)


def test_empty_performance_is_scored_without_crash() -> None:
    silent = drum.play(lambda x: torch.zeros(x.shape[0], 40), torch.zeros(1, 400), CFG, start_phi=0.5)
    assert drum.strict_cosine([], silent.onset_times(0), 400) == 1.0


def test_network_maps_32_inputs_to_bounded_commands() -> None:
    torch.manual_seed(0)
    y = drum.make_network(CFG, (16,))(torch.randn(5, 32) * 100)
    assert y.shape == (5, 40) and y.abs().max() <= 30.0


def test_headroom_bounds_outputs_past_the_limit_and_the_plant_clips() -> None:
    torch.manual_seed(0)
    x = torch.randn(64, 32) * 100
    y = drum.make_network(CFG, (16,), headroom=1.5)(x)
    assert y.abs().max() <= 45.0 and y.abs().max() > 30.0  # not bounded at the plant's limit
    state = StickState.rest(64, 0.5)
    same = simulate(state, commands_to_ms(y, CFG), CFG)
    clipped = simulate(state, commands_to_ms(y.clamp(-30, 30), CFG), CFG)
    assert torch.equal(same.phi, clipped.phi)  # beyond the limit is the limit
    with pytest.raises(ValueError, match="headroom"):
        drum.make_network(CFG, (16,), headroom=0.5)


# -- test material -----------------------------------------------------------------------

def test_random_rhythms_are_seeded_playable_and_spaced() -> None:
    short = StrokeModel(duration_ms=3000)
    a, _, _ = random_rhythms(4, CFG, seed=3, model=short)
    b, _, _ = random_rhythms(4, CFG, seed=3, model=short)
    c, _, _ = random_rhythms(4, CFG, seed=4, model=short)
    assert all(np.array_equal(x.onsets_ms, y.onsets_ms) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0].onsets_ms, c[0].onsets_ms)
    for r in a:
        assert len(r.onsets_ms) > 3 and np.diff(r.onsets_ms).min() >= CFG.min_ioi_ms


def test_training_windows_hold_states_and_bins() -> None:
    x = training_windows(2, CFG, seed=5)
    assert x.shape == (2 * 50, 32)  # window-major: row w * 2 + r is window w of rhythm r
    rhythms, phi0, omega0 = random_rhythms(2, CFG, seed=5, with_states=True)
    bins = to_grid(rhythms, 10_000).view(2, -1, CFG.bin_ms).amax(-1)  # [rhythms, 1000 bins]
    for w in (0, 7, 49):
        for r in range(2):
            row = x[w * 2 + r]
            assert row[0] == phi0[r, w] / CFG.phi_max and row[1] == omega0[r, w] / CFG.command_scale
            ahead = bins[r, 20 * w : 20 * w + 30]  # the window's 20 bins and 10 of look-ahead
            assert torch.equal(row[2:2 + len(ahead)], ahead)
    assert x[:, 2:].sum() > 0 and x[:, 0].std() > 0  # targets and varied stick states


def test_metric_patterns_are_regular_with_rests() -> None:
    for r in metric_patterns(5, CFG, seed=0):
        gaps = np.diff(r.onsets_ms)
        assert gaps.min() >= CFG.min_ioi_ms - 1 and len(r.onsets_ms) > 5


def test_to_grid() -> None:
    from cntrain.tasks.drum_material import Rhythm

    g = to_grid([Rhythm(np.array([0.0, 12.7, 399.9]), 400)], 400)
    assert g.shape == (1, 400) and g[0].nonzero().flatten().tolist() == [0, 12, 399]


# -- rhythm files ------------------------------------------------------------------------

def test_read_rhythm_file(tmp_path: Path) -> None:
    p = tmp_path / "r.txt"
    p.write_text("# onsets in ms\n100\n\n250.5  # snare\n250.5\n900\n")
    r = read_rhythm_file(p)
    assert r.onsets_ms.tolist() == [100.0, 250.5, 250.5, 900.0] and r.duration_ms == 2000


@pytest.mark.parametrize("text, msg", [
    ("100\n90\n", "line 2: onset 90 ms comes before the previous onset 100 ms"),
    ("100\n-5\n", "line 2: onset time -5 ms is negative"),
    ("# header\n100\nabc\n", "line 3: cannot read 'abc'"),
    ("1e400\n", "line 1"),
])
def test_bad_rhythm_files_name_the_line(tmp_path: Path, text: str, msg: str) -> None:
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(RhythmFileError, match=msg):
        read_rhythm_file(p)


def test_binary_rhythm_file(tmp_path: Path) -> None:
    p = tmp_path / "r.mid"
    p.write_bytes(b"MThd\x00\x00\x00\x06\xff\xfe")
    with pytest.raises(RhythmFileError, match="not a text file"):
        read_rhythm_file(p)


def test_empty_rhythm_file(tmp_path: Path) -> None:
    p = tmp_path / "empty.txt"
    p.write_text("# nothing\n")
    r = read_rhythm_file(p)
    assert len(r.onsets_ms) == 0 and r.duration_ms == 1000
    assert drum.strict_cosine(r.onsets_ms, [], r.duration_ms) == 1.0


# -- the task interface ------------------------------------------------------------------

def test_task_puts_windows_critic_network_and_table_6_together() -> None:
    from cntrain.baselines.stroke import StrokeController

    windows = training_windows(2, CFG, seed=5)
    task = drum.task(CFG, windows=windows, hidden=(8,), n_test=1, test_duration_ms=2000)
    assert task.name == "drum" and task.paper == {"cnt": {"sim": 1.0, "real": 0.86}}
    x = task.sample(16, torch.Generator().manual_seed(0))
    assert x.shape == (16, 32) and torch.equal(x, task.inputs(16, 0))  # drawn by the generator alone
    assert all(any(torch.equal(row, w) for w in windows) for row in x)  # rows of the given windows
    nets = [task.make_network() for _ in range(3)]
    y = torch.stack([n(x) for n in nets])
    assert y.shape == (3, 16, 40) and task.critic(x, y).shape == (3, 16)
    assert task.evaluate is not None
    scores = task.evaluate(StrokeController(CFG))  # type: ignore[arg-type]
    # the scripted controller's Table 6 figures (README): exact in simulation, 0.656 on the stand-in
    assert scores["sim"] > 0.99 and scores["real"] == pytest.approx(0.6557, abs=2e-3)
