from cntrain.bench_pendulum import _throughput


def test_batched_critic_outpaces_gymnasium() -> None:
    batched, gym_rate = _throughput(0.2)
    assert gym_rate > 0 and batched > 10 * gym_rate
