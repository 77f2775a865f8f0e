"""``cntrain bench es``: its rows, its argument checks (timings are the command's)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("evotorch")

from cntrain.bench_es import bench_es  # noqa: E402
from cntrain.cli import main  # noqa: E402
from cntrain.compare_tasks import build  # noqa: E402


def test_bench_es_times_each_searcher_both_ways_at_the_tuned_settings() -> None:
    out = bench_es("arm", ["snes", "cem"], batch=2, repeats=1, calls=1)
    assert set(out["ms_per_generation"]) == {"snes", "cem"}
    for row in out["ms_per_generation"].values():
        assert row["evotorch"] > 0 and row["blocked"] > 0
        assert row["speedup"] == pytest.approx(row["evotorch"] / row["blocked"])
    assert out["settings"]["snes"]["batch"] == 2 and out["settings"]["snes"]["popsize"] == 64
    assert out["params"] == sum(p.numel() for p in build("arm").task.make_network().parameters())
    assert out["task"] == "arm" and out["repeats"] == 1 and out["calls"] == 1


def test_cli_bench_es_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "es", "--task", "arm", "--algorithms", "pgpe", "--batch", "1",
                 "--repeats", "1", "--calls", "1"]) == 0
    assert set(json.loads(capsys.readouterr().out)["ms_per_generation"]) == {"pgpe"}


@pytest.mark.parametrize("args, names", [
    (["--task", "nope"], "--task"), (["--algorithms", "snes,adam"], "--algorithms"),
    (["--algorithms", ","], "--algorithms"), (["--batch", "0"], "--batch must be >= 1, got 0"),
    (["--repeats", "0"], "--repeats must"), (["--calls", "-1"], "--calls must be >= 1, got -1"),
])
def test_cli_bench_es_refuses_bad_arguments_in_one_line(args: list[str], names: str,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "es", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert names in err and "\n" not in err


def test_cli_bench_es_without_the_extra_names_it(monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "evotorch", None)  # as if not installed
    assert main(["bench", "es", "--task", "arm", "--repeats", "1", "--calls", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cntrain[peers]" in err and "\n" not in err


def test_bench_es_stdout_is_json_alone() -> None:  # EvoTorch's import logs to stdout
    import subprocess
    import sys

    argv = ["bench", "es", "--task", "arm", "--algorithms", "cem", "--repeats", "1", "--calls", "1"]
    out = subprocess.run([sys.executable, "-m", "cntrain.cli", *argv], capture_output=True, text=True,
                         check=True).stdout
    assert set(json.loads(out)["ms_per_generation"]) == {"cem"}
