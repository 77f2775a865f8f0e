import pytest

from cntrain.bench_pendulum import _throughput, bench_pendulum, lower_median


def test_throughput_reports_two_step_rates() -> None:
    batched, gym_rate = _throughput(0.05)  # a command's figures (`cntrain bench pendulum`), not asserted
    assert isinstance(batched, float) and isinstance(gym_rate, float) and batched > 0 and gym_rate > 0


def test_lower_median_counts_unreached_targets_as_slowest() -> None:
    assert lower_median([3.0]) == 3.0
    assert lower_median([None]) is None
    assert lower_median([5.0, None, 1.0, 2.0]) == 2.0  # ordered 1, 2, 5, None: the lower middle
    assert lower_median([None, 4.0, None]) is None


def test_bad_arguments_fail_before_any_work() -> None:
    with pytest.raises(ValueError, match="at least one training seed"):
        bench_pendulum(seeds=())
    with pytest.raises(ValueError, match="explore-sigma"):
        bench_pendulum(explore_sigma=-0.1)
    with pytest.raises(ValueError, match="explore-samples"):
        bench_pendulum(explore_samples=4)  # draws without noise


def test_cnt_timing_trains_with_the_requested_noise_draws(monkeypatch: pytest.MonkeyPatch) -> None:
    import cntrain.bench_pendulum as bench

    seen: dict[str, object] = {}

    class Stop(Exception):
        pass

    def trainer(*args: object, **kwargs: object) -> None:
        seen.update(kwargs)
        raise Stop

    monkeypatch.setattr(bench, "CollaborativeTrainer", trainer)
    with pytest.raises(Stop):
        bench._cnt_time(-150.0, 10_000, seed=3, explore_sigma=0.3, explore_samples=4)
    assert seen["explore_sigma"] == 0.3 and seen["explore_samples"] == 4 and seen["seed"] == 3


def test_cnt_timing_stops_at_the_first_period_on_target(monkeypatch: pytest.MonkeyPatch) -> None:
    import cntrain.bench_pendulum as bench

    for name, value in {"QUICK_STEPS": 40, "EVAL_EVERY": 20, "VAL_EPISODES": 8}.items():
        monkeypatch.setattr(bench, name, value)
    hit, trace = bench._cnt_time(-1e9, 10_000, seed=0)  # any return reaches it: the first period
    assert len(trace) == 1 and hit == trace[0][0] and hit >= 0
    never, trace = bench._cnt_time(0.0, 10_000, seed=0)  # a return of 0 is out of reach: every period
    assert never is None and len(trace) == 2 and trace[0][0] < trace[1][0]
