import json
from pathlib import Path

import pytest

from cntrain.cli import main

TINY = [
    "--hidden",
    "8",
    "8",
    "--max-steps",
    "60",
    "--eval-every",
    "30",
    "--n-val",
    "100",
    "--n-test",
    "200",
    "--quiet",
]


def test_reproduce_griewank(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "griewank", "--budget", "quick", "--out", str(tmp_path / "r"), *TINY]) == 0
    out = capsys.readouterr().out
    assert "theta_1" in out and "results.json" in out
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    assert doc["config"]["max_steps"] == 60 and doc["budget"] == "quick"


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--budget", "huge"], "unknown budget"),
        (["--lr", "0"], "--lr"),
        (["--n-networks", "1"], "n-networks"),
        (["--batch-size", "0"], "batch-size"),
        (["--lr", "abc"], "could not convert"),
        (["--no-such-flag"], "Unrecognized options"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], msg: str
) -> None:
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
    assert {
        "width",
        "supervised_ms",
        "cnt_stacked_ms",
        "cnt_loop_ms",
        "critic_ms",
        "ratio_stacked",
        "ratio_loop",
    } <= set(row)
    assert row["width"] == 8 and row["cnt_stacked_ms"] > 0


def test_bench_bad_widths(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "step", "--widths", "a,b"]) == 2


def test_eval_pendulum_network_and_sb3_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from cntrain.baselines.sb3 import train_sb3
    from cntrain.experiments import pendulum as exp

    exp.run(
        exp.config_for(
            "quick",
            out=tmp_path / "p",
            hidden=(8,),
            max_steps=20,
            eval_every=10,
            n_val=16,
            batch_size=16,
            quiet=True,
            episodes=(2,),
            methods=("cnt",),
        )
    )
    capsys.readouterr()
    assert (
        main(
            [
                "eval",
                "pendulum",
                "--checkpoint",
                str(tmp_path / "p/checkpoints/cnt.pt"),
                "--episodes",
                "3",
                "--eval-seed",
                "5",
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    assert doc["episodes"] == 3 and doc["apply"] == 5 and doc["mean"] < 0
    args = ["eval", "pendulum", "--checkpoint", str(tmp_path / "p/checkpoints/cnt.pt"), "--episodes", "3",
            "--eval-seed", "5", "--rollout", "--rollout-candidates", "4"]
    assert main(args) == 0
    rolled = json.loads(capsys.readouterr().out)
    assert rolled["rollout"] == {"candidates": 4, "sigma": 1.5, "base_apply": 5} and rolled["apply"] == 5
    assert rolled["mean"] >= doc["mean"] - 1.0
    assert main([*args, "--rollout-sigma", "-1"]) == 2
    assert "sigma must be a finite std" in capsys.readouterr().err
    train_sb3("sac", steps=50, save=tmp_path / "sac.zip")
    assert main(["eval", "pendulum", "--checkpoint", str(tmp_path / "sac.zip"), "--episodes", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["apply"] == 1


def test_eval_pendulum_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "pendulum", "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["eval", "pendulum", "--checkpoint", str(tmp_path / "none.pt"), "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err
def test_reproduce_ik_sizes_comma_list(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["reproduce", "ik", "--budget", "quick", "--out", str(tmp_path / "r"), "--sizes", "8,4",
            "--depth", "1",
            "--max-steps", "10", "--eval-every", "10", "--baseline-steps", "5", "--ensemble-steps", "5",
            "--ensemble-parts", "2", "--n-val", "20", "--n-test", "30", "--n-paper-test", "10",
            "--jacobian-retries", "1", "--jacobian-iterations", "5", "--quiet"]
    assert main(args) == 0
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    assert doc["config"]["sizes"] == [8, 4] and "theta3@4" in doc["rows"] and "ensemble@8" in doc["rows"]
    assert "Inverse kinematics" in capsys.readouterr().out


def test_reproduce_fk_tiny(tmp_path: Path) -> None:
    assert main(["reproduce", "fk", "--budget", "quick", "--out", str(tmp_path / "r"), "--hidden", "8",
                 "--max-steps", "20", "--eval-every", "10", "--n-val", "20", "--n-test", "30",
                 "--quiet"]) == 0
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    assert set(doc["rows"]) == {"phi", "theta1", "theta2", "theta3"} and doc["unit"] == "cm"


@pytest.mark.parametrize("args, msg", [
    (["reproduce", "ik", "--urdf", "/no/such.urdf", "--ee", "tip"], "does not exist"),
    (["reproduce", "fk", "--ee", "no_link"], "no link 'no_link'"),
    (["reproduce", "ik", "--urdf", "/no/such.urdf"], "--ee"),
    (["bench", "ik", "--checkpoint", "/no/such.pt"], "does not exist"),
])
def test_kinematics_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                               msg: str) -> None:
    assert main([*args, *(["--out", str(tmp_path / "r")] if args[0] == "reproduce" else [])]) == 2
    assert msg in capsys.readouterr().err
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


def test_reproduce_drum_recipe_applies_before_the_other_flags(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "perf.txt").write_text("250\n600\n")
    args = ["reproduce", "drum", "--budget", "quick", "--recipe", "recommended", "--aim-ms", "-2",
            "--out", str(tmp_path / "r"), "--rhythm-file", str(tmp_path / "perf.txt"), *DRUM_TINY]
    assert main(args) == 0
    assert "recipe `recommended`" in capsys.readouterr().out  # table.md names it
    cfg = json.loads((tmp_path / "r" / "results.json").read_text())["config"]
    assert (cfg["recipe"], cfg["corners"], cfg["explore_sigma"]) == ("recommended", True, 2.0)
    assert cfg["headroom"] == 1.5
    assert (cfg["aim_ms"], cfg["max_steps"], cfg["batch_size"]) == (-2.0, 4, 16)  # the flags given win


def test_reproduce_drum_unknown_recipe_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "drum", "--recipe", "best", "--out", str(tmp_path / "r"), *DRUM_TINY]) == 2
    assert "--recipe" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_reproduce_drum_bad_rhythm_file_exits_2_naming_the_line(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "perf.txt").write_text("250\n600\n550\n")
    code = main(["reproduce", "drum", "--out", str(tmp_path / "r"), "--rhythm-file",
                 str(tmp_path / "perf.txt"), *DRUM_TINY])
    err = capsys.readouterr().err
    assert code == 2 and "line 3: onset 550 ms comes before the previous onset 600 ms" in err
    assert not (tmp_path / "r").exists()
