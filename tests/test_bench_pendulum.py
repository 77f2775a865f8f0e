import pytest

from cntrain.bench_pendulum import _throughput, bench_pendulum, lower_median


def test_batched_critic_outpaces_gymnasium() -> None:
    batched, gym_rate = _throughput(0.2)
    assert gym_rate > 0 and batched > 10 * gym_rate


def test_lower_median_counts_unreached_targets_as_slowest() -> None:
    assert lower_median([3.0]) == 3.0
    assert lower_median([None]) is None
    assert lower_median([5.0, None, 1.0, 2.0]) == 2.0  # ordered 1, 2, 5, None: the lower middle
    assert lower_median([None, 4.0, None]) is None


def test_bad_arguments_fail_before_any_work() -> None:
    with pytest.raises(ValueError, match="at least one training seed"):
        bench_pendulum(seeds=())
    with pytest.raises(ValueError, match="explore_sigma"):
        bench_pendulum(explore_sigma=-0.1)
