"""The scripted stroke controller (model-based baseline of the drum task)."""

import numpy as np
import pytest
import torch

from cntrain.baselines.stroke import StrokeController, StrokeSettings, impact_table
from cntrain.tasks import drum
from cntrain.tasks.drum_material import Rhythm, random_rhythms, to_grid
from cntrain.tasks.drum_plant import DrumConfig

CFG = DrumConfig()


def test_impact_table_matches_the_hand_worked_strike() -> None:
    # from rest at phi = 1 with u = -30 the stick reaches the head in plant step 50 (tests/tasks)
    table = impact_table(CFG, StrokeSettings())
    assert table[-1, 15, -1].item() == 50.0  # phi = 1, omega = 0, U = 30
    assert table[-1, 15, 0].item() > 50.0  # slower strokes land later
    assert torch.isinf(table[-1, -1, 0])  # rising at 30 rad/s with a -3 command: no contact in 300 ms


def _play(onsets_ms: list[float], duration_ms: int) -> np.ndarray:
    rhythm = Rhythm(np.asarray(onsets_ms), duration_ms)
    return drum.play(StrokeController(CFG), to_grid([rhythm], duration_ms), CFG).onset_times(0)


def test_plays_the_shortest_interval_of_the_test_rhythms() -> None:
    # min_ioi_ms (60 ms) is playable: a burst at that interval, hit bin by bin
    targets = [300.0 + CFG.min_ioi_ms * k for k in range(8)]
    produced = _play(targets, 1200)
    assert drum.strict_cosine(targets, produced, 1200) == pytest.approx(1.0)


def test_silent_without_targets() -> None:
    assert len(_play([], 1000)) == 0


def test_plays_a_random_playable_rhythm_exactly_in_simulation() -> None:
    from cntrain.tasks.drum_material import StrokeModel

    rhythm = random_rhythms(1, CFG, seed=11, model=StrokeModel(duration_ms=3000))[0][0]
    produced = drum.play(StrokeController(CFG), to_grid([rhythm], 3000), CFG).onset_times(0)
    assert drum.strict_cosine(rhythm.onsets_ms, produced, 3000) == pytest.approx(1.0)
    err, matched = drum.timing_error_ms(rhythm.onsets_ms, produced)
    assert matched == len(rhythm.onsets_ms) and err < 5.0


@pytest.mark.parametrize("batch", [1, 3])
def test_output_shape_and_limits(batch: int) -> None:
    x = torch.zeros(batch, 32)
    x[:, 0] = 0.5
    x[:, 2 + 10] = 1.0
    u = StrokeController(CFG)(x)
    assert u.shape == (batch, 40) and u.abs().max() <= 30.0
