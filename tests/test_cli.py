import json
from pathlib import Path

import pytest

from cntrain.cli import main

TINY = ["--hidden", "8", "8", "--max-steps", "60", "--eval-every", "30", "--n-val", "100", "--n-test", "200",
        "--quiet"]


def test_reproduce_griewank(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "griewank", "--budget", "quick", "--out", str(tmp_path / "r"), *TINY]) == 0
    out = capsys.readouterr().out
    assert "theta_1" in out and "results.json" in out
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    assert doc["config"]["max_steps"] == 60 and doc["budget"] == "quick"


@pytest.mark.parametrize(
    "args, msg",
    [(["--budget", "huge"], "unknown budget"), (["--lr", "0"], "--lr"), (["--n-networks", "1"], "n-networks"),
     (["--batch-size", "0"], "batch-size"), (["--lr", "abc"], "could not convert"),
     (["--no-such-flag"], "Unrecognized options")],
)
def test_bad_arguments_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            args: list[str], msg: str) -> None:
    code = main(["reproduce", "griewank", "--out", str(tmp_path / "r"), *TINY, *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and msg in err and "\n" not in err
    assert not (tmp_path / "r").exists()


def test_existing_out_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "x").write_text("")
    assert main(["reproduce", "griewank", "--out", str(tmp_path / "r"), *TINY]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_unknown_experiment_exits_2() -> None:
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "nope"])
    assert e.value.code == 2


def test_bench_step(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "step", "--widths", "8", "--repeats", "1"]) == 0
    row = json.loads(capsys.readouterr().out)["rows"][0]
    assert {"width", "supervised_ms", "cnt_stacked_ms", "cnt_loop_ms", "critic_ms", "ratio_stacked",
            "ratio_loop"} <= set(row)
    assert row["width"] == 8 and row["cnt_stacked_ms"] > 0


def test_bench_bad_widths(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "step", "--widths", "a,b"]) == 2


DRUM_TINY = ["--hidden", "8", "--max-steps", "4", "--eval-every", "2", "--n-train-rhythms", "2",
             "--n-val-rhythms", "1", "--n-test-random", "1", "--n-test-metric", "1",
             "--test-duration-ms", "1000", "--replay-rounds", "0", "--batch-size", "16",
             "--plot-from-s", "0", "--quiet"]


def test_reproduce_drum(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "perf.txt").write_text("250\n600\n")
    args = ["reproduce", "drum", "--budget", "quick", "--out", str(tmp_path / "r"), "--rhythm-file",
            str(tmp_path / "perf.txt"), *DRUM_TINY]
    assert main(args) == 0
    assert "scripted" in capsys.readouterr().out
    assert json.loads((tmp_path / "r" / "results.json").read_text())["config"]["max_steps"] == 4


def test_reproduce_drum_bad_rhythm_file_exits_2_naming_the_line(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "perf.txt").write_text("250\n600\n550\n")
    code = main(["reproduce", "drum", "--out", str(tmp_path / "r"), "--rhythm-file",
                 str(tmp_path / "perf.txt"), *DRUM_TINY])
    err = capsys.readouterr().err
    assert code == 2 and "line 3: onset 550 ms comes before the previous onset 600 ms" in err
    assert not (tmp_path / "r").exists()
