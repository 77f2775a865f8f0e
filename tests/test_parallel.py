"""RayCritic (cntrain.parallel) against the in-process critic, on a local Ray started here.

Starting a Ray worker costs a second or more (it imports torch), so the tests share one Ray and
one three-actor critic, whose faults are asked for through the inputs (:data:`SLEEP` etc.)."""

from __future__ import annotations

import functools
import logging
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import pytest
import torch
from torch import Tensor

from cntrain import CollaborativeTrainer, CriticError, MissingExtraError, mlp
from cntrain.parallel import RayCritic

ray = pytest.importorskip("ray")

SLEEP, CRASH, RAISE, MALFORMED = 1e6 + 1, 1e6 + 2, 1e6 + 3, 1e6 + 4  # in any x row: that fault


class RowCritic:
    """Scores each (network, input) row on its own; an input holding a fault code triggers it."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        time.sleep(self.delay_s + 0.5 * bool((x == SLEEP).any()))
        if (x == CRASH).any():
            os._exit(3)
        if (x == RAISE).any():
            raise KeyError("no such joint")
        if (x == MALFORMED).any():
            return y.sum()
        return score(x, y)


def score(x: Tensor, y: Tensor) -> Tensor:
    """``x: [B, *in]``, ``y: [N, B, *out]`` -> ``[N, B]``, each row on its own."""
    target = torch.sin(x.flatten(1)).sum(-1, keepdim=True)  # [B, 1]
    return -((y.flatten(2) - target) ** 2).sum(-1) + torch.cos(y.flatten(2)).prod(-1)


def broken_factory() -> RowCritic:
    raise FileNotFoundError("model.xml")


def hangs_once(marker: Path) -> RowCritic:
    """The first actor built hangs on its first call; the rest score at once."""
    first = not marker.exists()
    marker.touch()
    return RowCritic(delay_s=60.0 if first else 0.0)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray.init(num_cpus=4, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False,
             _system_config={"worker_niceness": 0})
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import tests/
    yield
    ray.shutdown()


def _three(transport: Literal["socket", "ray"]) -> Iterator[RayCritic]:
    with RayCritic(RowCritic, actors=3, chunks_per_actor=2, transport=transport) as critic:
        assert critic.transport == transport
        yield critic
    assert critic.actor_handles == (None,) * 3  # the with block ended the actors
    with pytest.raises(RuntimeError, match="RayCritic is closed"):
        critic(torch.zeros(1, 1), torch.zeros(2, 1, 1))


@pytest.fixture(scope="module")
def three(local_ray: None) -> Iterator[RayCritic]:
    """Rows over sockets (the default)."""
    yield from _three("socket")


@pytest.fixture(scope="module")
def three_ray(local_ray: None) -> Iterator[RayCritic]:
    """Rows as Ray actor calls."""
    yield from _three("ray")


BOTH = pytest.mark.parametrize("transport", ["three", "three_ray"])


@BOTH
@pytest.mark.parametrize("shape", [(3, 257, 5), (5, 7, 2), (1, 2, 3), (1, 1, 4), (2, 3, 2, 2)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_scores_equal_the_in_process_critic_bit_for_bit(
        transport: str, shape: tuple[int, ...], dtype: torch.dtype, request: pytest.FixtureRequest) -> None:
    three = request.getfixturevalue(transport)
    g = torch.Generator().manual_seed(sum(shape))
    n, b, *out = shape  # (1, 2): fewer rows than actors; (1, 1): one row
    x = torch.randn(b, 3, 2, generator=g, dtype=dtype)  # inputs of any shape [B, *in]
    y = torch.randn(n, b, *out, generator=g, dtype=dtype)
    expected = score(x, y)
    got = three(x, y)
    assert got.dtype == expected.dtype and torch.equal(got, expected)


def test_rows_come_back_in_order_from_every_actor(three: RayCritic) -> None:
    x, y = torch.randn(11, 2), torch.randn(4, 11, 2)  # 44 rows in 6 chunks of 7 or 8
    expected = score(x, y)
    assert expected.flatten().unique().numel() == 44  # distinct scores: a swapped row would show
    before = list(three.stats.by_actor)
    assert torch.equal(three(x, y), expected)
    assert [a - c for a, c in zip(three.stats.by_actor, before, strict=True)] == [15, 15, 14]


@BOTH
def test_each_chunk_gets_the_fewest_bytes(transport: str, request: pytest.FixtureRequest) -> None:
    three = request.getfixturevalue(transport)
    x, y = torch.randn(300, 100, dtype=torch.float64), torch.randn(12, 300, 2)  # x: 240 kB
    sent = three.stats.bytes_sent
    assert torch.equal(three(x, y), score(x, y))  # 6 chunks of 600 rows need all of x:
    copies = 3 if three.transport == "socket" else 1  # once per actor, or put once and shared
    assert three.stats.bytes_sent - sent == copies * x.numel() * 8 + y.numel() * 4
    sent = three.stats.bytes_sent
    assert torch.equal(three(x, y[:2]), score(x, y[:2]))  # 6 chunks of 100 rows: just their rows of x
    assert three.stats.bytes_sent - sent == 600 * 100 * 8 + 2 * 300 * 2 * 4


@BOTH
def test_an_actor_killed_mid_call_is_restarted_and_its_chunks_retried(
        transport: str, request: pytest.FixtureRequest) -> None:
    three = request.getfixturevalue(transport)
    x, y = torch.randn(8, 2), torch.randn(3, 8, 2)
    x[:, 1] = SLEEP  # every chunk takes 0.5 s
    restarts, retries = three.stats.restarts, three.stats.retries
    killer = threading.Timer(0.2, lambda: ray.kill(three.actor_handles[1]))
    killer.start()
    got = three(x, y)
    killer.join()
    assert torch.equal(got, score(x, y))
    assert three.stats.restarts - restarts == 1 and three.stats.retries - retries == 2  # its 2 chunks


def test_a_restarted_actor_gets_x_again_before_chunks_that_reuse_it(three: RayCritic) -> None:
    x, y = torch.randn(2, 2), torch.randn(12, 2, 2)  # 24 rows, 6 chunks of 4 >= B: x sent once per actor
    x[:, 1] = SLEEP
    restarts = three.stats.restarts
    killer = threading.Timer(0.2, lambda: ray.kill(three.actor_handles[2]))
    killer.start()
    got = three(x, y)
    killer.join()
    assert torch.equal(got, score(x, y)) and three.stats.restarts - restarts == 1


@pytest.mark.slow  # three worker starts (24 s here at a load of 10)
def test_a_critic_that_always_crashes_names_the_actor(three: RayCritic) -> None:
    x, y = torch.full((1, 2), CRASH), torch.zeros(1, 1, 1)  # one row: actor 0's first chunk
    with pytest.raises(CriticError, match=r"RayCritic actor 0 of 3 \(pid \d+ on .*\) failed twice on "
                                          r"rows 0\.\.0 of 1, restarted in between: The actor is dead"):
        three(x, y)
    x.zero_()
    assert torch.equal(three(x, y), score(x, y))  # the next call replaces the dead actor


@BOTH
def test_a_raising_or_malformed_critic_is_named_and_not_retried(transport: str,
                                                                request: pytest.FixtureRequest) -> None:
    three = request.getfixturevalue(transport)
    restarts = three.stats.restarts
    x = torch.zeros(4, 1)
    x[3] = RAISE  # rows 3, 7 and 11 of 12: chunks 1 (actor 0), 3 (actor 1) and 5 (actor 2)
    with pytest.raises(CriticError, match=r"critic 'RowCritic' on RayCritic actor 0 of 3 \(pid .*\) raised "
                                          r"KeyError: 'no such joint' \(rows 2\.\.3 of 12\)"):
        three(x, torch.zeros(3, 4, 1))
    x[3] = MALFORMED
    with pytest.raises(CriticError, match=r"returned shape \(\) torch.float32 for a chunk called as "
                                          r"critic\(x \[2, \.\.\.\], y \[1, 2, \.\.\.\]\); expected"):
        three(x, torch.zeros(3, 4, 1))
    assert three.stats.restarts == restarts
    x, y = torch.randn(4, 1), torch.randn(3, 4, 1)  # the other actors' unread scores do not leak
    assert torch.equal(three(x, y), score(x, y)) and three.stats.restarts == restarts


def test_a_call_interrupted_by_ctrl_c_leaves_the_next_one_right(three: RayCritic) -> None:
    x, y = torch.randn(8, 2), torch.randn(3, 8, 2)
    x[:, 1] = SLEEP  # every chunk takes 0.5 s: Ctrl-C arrives while the driver waits
    restarts = three.stats.restarts
    # Ctrl-C is pressed every 50 ms from 0.2 s on until the call has raised, and only the first
    # press handled raises (a single press once failed to interrupt the call in CI; cause not found).
    raised: list[bool] = []
    pressed: list[float] = []
    done = threading.Event()

    def on_sigint(signum: int, frame: object) -> None:
        if not raised:
            raised.append(True)
            raise KeyboardInterrupt

    def press() -> None:
        done.wait(0.2)
        while not done.is_set():
            pressed.append(time.perf_counter() - t0)
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)  # type: ignore[arg-type]
            done.wait(0.05)

    previous = signal.signal(signal.SIGINT, on_sigint)
    ctrl_c = threading.Thread(target=press)
    t0 = time.perf_counter()
    ctrl_c.start()
    try:
        three(x, y)
    except KeyboardInterrupt:
        pass
    else:  # say when the presses came, so that a failure tells a lost press from a late one
        pytest.fail(f"the call returned after {time.perf_counter() - t0:.3f} s without raising; presses at "
                    f"{[round(p, 3) for p in pressed]} s")
    finally:
        done.set()
        ctrl_c.join()
        signal.signal(signal.SIGINT, previous)
    x, y = torch.randn(8, 2), torch.randn(3, 8, 2)  # the interrupted call's scores are not taken
    assert torch.equal(three(x, y), score(x, y)) and three.stats.restarts == restarts


def test_training_with_ray_equals_training_in_process(three: RayCritic) -> None:
    def train(critic: RowCritic | RayCritic) -> tuple[dict[str, Tensor], list[list[float]]]:
        trainer = CollaborativeTrainer(lambda: mlp(2, [16], 3), critic, batch_size=33, seed=5, quiet=True)
        val = torch.randn(50, 2, generator=torch.Generator().manual_seed(1))
        result = trainer.fit(lambda b, g: torch.randn(b, 2, generator=g), max_steps=6, val_inputs=val,
                             eval_every=3)
        return trainer.ensemble.stacked_state(), result.history.val_score

    (local, local_val), (remote, remote_val) = train(RowCritic()), train(three)
    assert local_val == remote_val
    assert all(torch.equal(local[k], remote[k]) for k in local)


@pytest.mark.slow  # one worker start
def test_a_failing_factory_fails_at_construction(local_ray: None) -> None:
    with pytest.raises(CriticError, match=r"RayCritic actor 0 of 1 .*factory 'broken_factory' failed: "
                                          r".*FileNotFoundError: model\.xml"):
        RayCritic(broken_factory, actors=1)


@pytest.mark.slow
def test_a_hung_actor_is_replaced_after_timeout(local_ray: None, tmp_path: Path) -> None:
    x, y = torch.randn(4, 2), torch.randn(3, 4, 2)
    with RayCritic(functools.partial(hangs_once, tmp_path / "hung"), actors=1, timeout_s=1.0) as critic:
        assert torch.equal(critic(x, y), score(x, y)) and critic.stats.restarts == 1


def test_bad_arguments_are_rejected_before_ray_starts() -> None:
    with pytest.raises(ValueError, match="actors must be an integer >= 1, got 0"):
        RayCritic(RowCritic, actors=0)
    with pytest.raises(ValueError, match="actors must be an integer >= 1, got True"):
        RayCritic(RowCritic, actors=True)
    with pytest.raises(ValueError, match="needs a critic factory.*got str"):
        RayCritic("critic.xml", actors=2)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'RowCritic' must take no arguments.*lambda: critic"):
        RayCritic(RowCritic(), actors=2)  # a critic, not a factory
    with pytest.raises(ValueError, match="chunks_per_actor must be an integer >= 1"):
        RayCritic(RowCritic, chunks_per_actor=0)
    with pytest.raises(ValueError, match="transport must be 'auto', 'socket' or 'ray', got 'tcp'"):
        RayCritic(RowCritic, transport="tcp")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="timeout_s must be a number of seconds > 0"):
        RayCritic(RowCritic, timeout_s=-1.0)
    with pytest.raises(ValueError, match="start_timeout_s must be a number of seconds > 0, got None"):
        RayCritic(RowCritic, start_timeout_s=None)  # type: ignore[arg-type]
    lock = threading.Lock()
    with pytest.raises(ValueError, match="cannot be pickled"):
        RayCritic(lambda: (lock, RowCritic())[1], actors=1)


def test_a_missing_ray_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(MissingExtraError, match=r"needs ray: pip install 'cntrain\[ray\]'"):
        RayCritic(RowCritic)


@pytest.mark.slow  # a Ray of its own, started and ended by RayCritic (10-25 s here)
def test_a_ray_critic_starts_ray_itself_and_its_close_ends_it() -> None:
    code = textwrap.dedent("""
        import functools, ray, torch
        from cntrain.bench_critic import SleepCritic
        from cntrain.parallel import RayCritic
        assert not ray.is_initialized()
        with RayCritic(functools.partial(SleepCritic, 0.0), actors=2) as critic:
            assert ray.is_initialized() and critic.transport == "socket"
            x, y = torch.randn(5, 3), torch.randn(3, 5, 25)
            assert torch.equal(critic(x, y), SleepCritic(0.0)(x, y))
        assert not ray.is_initialized()
        print("ended")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ended"), out.stderr[-3000:]
