"""``cntrain bench critic``: its critic, its report and its argument checks (timings are the command's)."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import pytest
import torch
from torch import Tensor

from cntrain import bench_critic as bench
from cntrain.cli import main


def test_sleep_critic_scores_rows_and_sleeps_per_row_or_per_call() -> None:
    x, y = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), torch.zeros(3, 2, 1)
    target = torch.tensor([0.0, float(torch.sin(torch.tensor(1.0)))])
    assert torch.equal(bench.SleepCritic(0.0)(x, y), -(target**2).expand(3, 2))
    t0 = time.perf_counter()
    bench.SleepCritic(us_per_row=5000.0)(x, y)  # 6 rows x 5 ms
    rows_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    bench.SleepCritic(us_per_row=0.0, latency_ms=30.0)(x, y)
    assert rows_s >= 0.03 and time.perf_counter() - t0 >= 0.03


class FakeRayCritic:
    """RayCritic's interface, in process: the report's arithmetic without starting Ray."""

    def __init__(self, factory: Any, actors: int, address: str | None = None,
                 transport: str = "auto") -> None:
        self.critic, self.actors, self.closed, self.transport = factory(), actors, False, transport
        self.stats = SimpleNamespace(calls=0, bytes_sent=0, bytes_received=0)

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        self.stats.calls += 1
        self.stats.bytes_sent += x.numel() * 4 + y.numel() * 4
        self.stats.bytes_received += y.shape[0] * y.shape[1] * 4
        return self.critic(x, y)

    def close(self) -> None:
        self.closed = True


def test_report_keys_speedups_bytes_and_the_extra_hook(monkeypatch: pytest.MonkeyPatch) -> None:
    import cntrain.parallel

    made: list[FakeRayCritic] = []
    monkeypatch.setattr(cntrain.parallel, "RayCritic", lambda *a, **k: made.append(FakeRayCritic(*a, **k))
                        or made[-1])

    def physics(actors: tuple[int, ...]) -> dict[str, Any]:
        return {"actors": list(actors)}

    out = bench.bench_critic(us_per_row=0.0, actors=(1, 2), repeats=1, extra=[physics])
    assert out["identical"] is True and out["rows_per_call"] == 3 * 256
    assert set(out) >= {"in_process", "actors_1", "actors_2", "ray_calls_1", "ray_calls_2", "speedup_1",
                        "speedup_2", "load_average_1min"}
    assert out["speedup_2"] == out["actors_2"]["speedup"] > 0  # the default transport's rows
    assert out["actors_2"]["transport"] == "socket" and out["ray_calls_2"]["transport"] == "ray"
    assert out["actors_2"]["bytes_per_call"] == 256 * 3 * 4 + 768 * 25 * 4 + 768 * 4
    assert out["actors_1"]["cnt_steps_per_s"] > 0 and "overhead_ms" in out["actors_2"]
    assert out["extra"] == {"physics": {"actors": [1, 2]}}
    assert [c.actors for c in made] == [1, 2, 1, 2] and all(c.closed for c in made)


@pytest.mark.parametrize("args, message", [
    (["--kind", "fixed"], "invalid choice"),
    (["--repeats", "0"], "--repeats be >= 1"),
    (["--actors", "0", "2"], "--actors must list integers >= 1"),
    (["--us-per-row", "-1"], "--us-per-row and --latency-ms must be >= 0"),
])
def test_bad_arguments_exit_2_before_any_work(args: list[str], message: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    if args[0] == "--kind":  # argparse's own choice check
        with pytest.raises(SystemExit) as exc:
            main(["bench", "critic", *args])
        assert exc.value.code == 2
    else:
        assert main(["bench", "critic", *args]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_a_real_run_on_ray_scores_identically() -> None:
    out = bench.bench_critic(us_per_row=10.0, actors=(1, 2), repeats=1)
    assert out["identical"] is True and out["actors_2"]["bytes_per_call"] > 0
    late = bench.bench_critic("latency", latency_ms=5.0, actors=(2,), repeats=1)
    assert late["identical"] is True and late["latency_ms"] == 5.0
