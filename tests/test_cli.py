"""The command line.  Most tests run a fake experiment registered for the test (the CLI's own
logic: presets, flags, help, errors, Ctrl-C); a few run a real one, named in the test."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import cntrain
from cntrain import cli
from cntrain.cli import main
from cntrain.experiments import EXPERIMENTS, Experiment


@dataclasses.dataclass
class FakeConfig:
    """A fake experiment for the CLI tests."""

    budget: str = "paper"
    """quick or paper."""
    out: Path = Path("runs/fake")
    """Output folder."""
    resume: bool = False
    """Continue an interrupted run."""
    overwrite: bool = False
    """Replace an existing output folder."""
    recipe: str = "paper"
    """paper or recommended, set before the other flags."""
    steps: int = 100
    """Training steps."""
    lr: float = 0.1
    """Learning rate."""
    sizes: tuple[int, ...] = (200,)
    """Hidden widths."""
    ctrl_c: bool = False
    """Raise KeyboardInterrupt(detail) in the run (a Ctrl-C)."""
    detail: str = ""
    """The message of that KeyboardInterrupt."""


@dataclasses.dataclass
class NoResumeConfig:
    """A fake experiment that cannot resume."""

    budget: str = "paper"
    """quick or paper."""
    out: Path = Path("runs/fake")
    """Output folder."""
    ctrl_c: bool = False
    """Raise KeyboardInterrupt(detail) in the run (a Ctrl-C)."""
    detail: str = ""
    """The message of that KeyboardInterrupt."""


BUDGETS = {"paper": {}, "quick": {"steps": 5, "lr": 0.2}}
RECIPES = {"paper": {}, "recommended": {"lr": 0.3, "sizes": (64, 64)}}


def config_for(budget: str, recipe: str = "paper", **overrides: Any) -> Any:
    if budget not in BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; choose one of {sorted(BUDGETS)}")
    if recipe not in RECIPES:
        raise ValueError(f"unknown --recipe {recipe!r}")
    return FakeConfig(budget=budget, recipe=recipe, **{**BUDGETS[budget], **RECIPES[recipe], **overrides})


def run(cfg: Any) -> dict[str, Any]:
    if cfg.ctrl_c:
        raise KeyboardInterrupt(cfg.detail)
    cfg.out.mkdir(parents=True)
    (cfg.out / "table.md").write_text("| fake | 1.0 |\n")
    doc = {"config": {k: getattr(cfg, k) for k in ("budget", "recipe", "steps", "lr", "sizes")},
           "wall_s": 0.5}
    (cfg.out / "results.json").write_text(json.dumps(doc))
    return doc


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> None:
    """Register the experiments ``fake`` and ``fake-noresume`` for one test."""
    import types

    monkeypatch.setitem(EXPERIMENTS, "fake", ("fake", "FakeConfig", "a fake experiment for the tests"))
    monkeypatch.setitem(EXPERIMENTS, "fake-noresume", ("fake", "NoResumeConfig", "cannot resume"))
    module = types.ModuleType("fake")

    def load(name: str) -> Experiment:
        if name == "fake":
            return Experiment(name, FakeConfig, config_for, run, module)
        if name == "fake-noresume":
            return Experiment(name, NoResumeConfig, lambda budget: NoResumeConfig(budget=budget), run, module)
        raise AssertionError(name)

    monkeypatch.setattr(cli, "load_experiment", load)


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out == f"cntrain {cntrain.__version__}\n"
    assert cntrain.__version__ == "0.1.0"


def test_help_imports_no_experiment_and_no_optional_dependency() -> None:
    code = ("import sys\nfrom cntrain.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
            "heavy = ('cntrain.experiments.', 'tyro', 'gymnasium', 'matplotlib', 'stable_baselines3', "
            "'librosa', 'numba', 'pytorch_kinematics', 'tensorboard', 'cntrain.tasks.pendulum')\n"
            "print(sorted(m for m in sys.modules if m.startswith(heavy)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "reproduce" in out and "--version" in out
    assert out.strip().splitlines()[-1] == "[]"


def test_reproduce_help_lists_the_experiments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "--help"]) == 0
    out = capsys.readouterr().out
    for name, (_, _, summary) in EXPERIMENTS.items():
        assert f"  {name}" in out and summary in out
    assert main(["reproduce"]) == 2  # no experiment: the same list, as a usage error
    assert "griewank" in capsys.readouterr().err


def test_reproduce_experiment_help_shows_its_flags(fake: None, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "fake", "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "--steps" in out and "Training steps." in out and "--recipe" in out


def test_budget_then_recipe_then_flags(fake: None, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r"
    assert main(["reproduce", "fake", "--steps", "7", "--recipe", "recommended", "--budget", "quick",
                 "--sizes", "8,4", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| fake | 1.0 |" in printed and str(out / "results.json") in printed and "0.5 s" in printed
    cfg = json.loads((out / "results.json").read_text())["config"]
    # budget (quick: steps 5, lr 0.2), then recipe (lr 0.3, sizes), then the flags given (steps 7, sizes)
    assert cfg == {"budget": "quick", "recipe": "recommended", "steps": 7, "lr": 0.3, "sizes": [8, 4]}


@pytest.mark.parametrize("args, msg", [
    (["--budget", "huge"], "unknown budget 'huge'"),
    (["--recipe", "best"], "unknown --recipe 'best'"),
    (["--lr", "abc"], "could not convert"),
    (["--no-such-flag"], "Unrecognized options"),
])
def test_bad_arguments_exit_2_with_one_line(fake: None, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            args: list[str], msg: str) -> None:
    code = main(["reproduce", "fake", "--out", str(tmp_path / "r"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("cntrain: error: ") and msg in err and "\n" not in err
    assert not (tmp_path / "r").exists()


def test_unknown_experiment_exits_2() -> None:
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "nope"])
    assert e.value.code == 2


@pytest.mark.parametrize("name, detail, expected", [
    ("fake", "checkpoint saved to /runs/x/ck.pt",
     "cntrain: interrupted; rerun the same command with --resume to continue from /runs/x/ck.pt"),
    ("fake", "", "cntrain: interrupted; rerun the same command with --resume to continue"),
    ("fake-noresume", "checkpoint saved to /runs/x/ck.pt",
     "cntrain: interrupted (checkpoint saved to /runs/x/ck.pt)"),
    ("fake-noresume", "", "cntrain: interrupted (no checkpoint yet)"),
    ("fake --overwrite", "checkpoint saved to /r/ck.pt",
     "cntrain: interrupted; rerun the same command with --resume in place of --overwrite to continue from "
     "/r/ck.pt"),
])
def test_ctrl_c_prints_one_line_and_advises_resume_only_where_there_is_one(
    fake: None, tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, detail: str, expected: str
) -> None:
    name, *more = name.split()
    args = ["reproduce", name, *more, "--out", str(tmp_path / "r"), "--ctrl-c", "--detail", detail]
    assert main(args) == 130
    assert capsys.readouterr().err == expected + "\n"


def test_missing_tyro_names_the_paper_extra(monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "tyro", None)  # as if not installed
    assert main(["reproduce", "griewank"]) == 2
    err = capsys.readouterr().err
    assert err == "cntrain: error: cntrain reproduce needs tyro: pip install 'cntrain[paper]'\n"


def test_experiment_with_a_missing_dependency_names_the_paper_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import cntrain.experiments as experiments

    real = experiments.importlib.import_module

    def no_gymnasium(name: str) -> Any:
        if name == "cntrain.experiments.pendulum":  # as if it imported gymnasium, not installed
            raise ModuleNotFoundError("No module named 'gymnasium'", name="gymnasium")
        return real(name)

    monkeypatch.setattr(experiments.importlib, "import_module", no_gymnasium)
    assert main(["reproduce", "pendulum"]) == 2
    assert capsys.readouterr().err == (
        "cntrain: error: cntrain reproduce pendulum needs gymnasium: pip install 'cntrain[paper]'\n")


def test_other_commands_name_the_extra_of_a_missing_module(monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    def missing(name: str) -> Any:
        def command(what: str, args: list[str]) -> int:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return command

    monkeypatch.setattr(cli, "_eval", missing("stable_baselines3.common"))
    assert main(["eval", "pendulum"]) == 2
    assert capsys.readouterr().err == (
        "cntrain: error: cntrain eval pendulum needs stable-baselines3: pip install 'cntrain[paper]'\n")
    monkeypatch.setattr(cli, "_eval", missing("cntrain.no_such_module"))  # our own: a bug, not an extra
    with pytest.raises(ModuleNotFoundError):
        main(["eval", "pendulum"])


# -- real experiments: each test names the one it runs --------------------------------------------

GRIEWANK_TINY = ["--hidden", "8", "8", "--max-steps", "60", "--eval-every", "30", "--n-val", "100",
                 "--n-test", "200", "--quiet"]


def test_reproduce_griewank(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Experiment: griewank (a 60-step run)."""
    assert main(["reproduce", "griewank", "--budget", "quick", "--out", str(tmp_path / "r"),
                 *GRIEWANK_TINY]) == 0
    out = capsys.readouterr().out
    assert "theta_1" in out and "results.json" in out
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    assert doc["config"]["max_steps"] == 60 and doc["budget"] == "quick"


@pytest.mark.parametrize("args, msg", [
    (["--lr", "0"], "--lr"),
    (["--n-networks", "1"], "n-networks"),
    (["--batch-size", "0"], "batch-size"),
])
def test_griewank_validation_exits_2_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                     args: list[str], msg: str) -> None:
    """Experiment: griewank (its checks, before training)."""
    code = main(["reproduce", "griewank", "--out", str(tmp_path / "r"), *GRIEWANK_TINY, *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and msg in err and "\n" not in err
    assert not (tmp_path / "r").exists()


def test_existing_out_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Experiment: griewank (the shared output folder rule)."""
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "x").write_text("")
    assert main(["reproduce", "griewank", "--out", str(tmp_path / "r"), *GRIEWANK_TINY]) == 2
    assert "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("args, msg", [
    (["reproduce", "ik", "--urdf", "/no/such.urdf", "--ee", "tip"], "does not exist"),
    (["reproduce", "fk", "--ee", "no_link"], "no link 'no_link'"),
    (["reproduce", "ik", "--urdf", "/no/such.urdf"], "--ee"),
    (["bench", "ik", "--checkpoint", "/no/such.pt"], "does not exist"),
])
def test_kinematics_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                               msg: str) -> None:
    """Experiments: ik and fk (their URDF checks, before training)."""
    assert main([*args, *(["--out", str(tmp_path / "r")] if args[0] == "reproduce" else [])]) == 2
    assert msg in capsys.readouterr().err


# -- bench and eval ----------------------------------------------------------------------------------

def test_bench_step(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "step", "--widths", "8", "--repeats", "1"]) == 0
    row = json.loads(capsys.readouterr().out)["rows"][0]
    keys = {"width", "supervised_ms", "cnt_stacked_ms", "cnt_loop_ms", "critic_ms", "ratio_stacked",
            "ratio_loop"}
    assert keys <= set(row) and row["width"] == 8 and row["backend_stacked"] == "fused"
    assert row["ratio_stacked"] == pytest.approx(row["cnt_stacked_ms"] / row["supervised_ms"])


def test_bench_bad_widths(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "step", "--widths", "a,b"]) == 2
    assert "--widths must be comma-separated integers" in capsys.readouterr().err


def test_eval_pendulum_network_and_sb3_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A saved (untrained) policy and an SB3 model through ``cntrain eval pendulum``."""
    from cntrain.baselines.sb3 import train_sb3
    from cntrain.tasks import pendulum as task

    torch.manual_seed(0)
    net = task.make_policy(hidden=(8,), horizon=25)
    cntrain.save_network(tmp_path / "net.pt", net, kind="pendulum")
    args = ["eval", "pendulum", "--checkpoint", str(tmp_path / "net.pt"), "--episodes", "3",
            "--eval-seed", "5"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"checkpoint", "apply", "eval_seed", "mean", "std", "episodes"} <= set(doc)
    assert (doc["episodes"], doc["apply"], doc["eval_seed"]) == (3, 5, 5)
    returns = task.run_episodes(task.network_planner(net), range(5, 8), apply=5)[0]  # the same episodes
    assert doc["mean"] == pytest.approx(float(np.mean(returns)))
    assert doc["std"] == pytest.approx(float(np.std(returns)))
    assert main([*args, "--rollout", "--rollout-candidates", "4"]) == 0
    rolled = json.loads(capsys.readouterr().out)
    assert rolled["rollout"] == {"candidates": 4, "sigma": 1.5, "base_apply": 5} and rolled["apply"] == 5
    assert main([*args, "--rollout", "--rollout-sigma", "-1"]) == 2
    assert "sigma must be a finite std" in capsys.readouterr().err
    assert main([*args, "--apply", "7"]) == 2  # 7 does not divide the 200-step episode
    assert "--apply 7" in capsys.readouterr().err
    train_sb3("sac", steps=50, save=tmp_path / "sac.zip")
    sb3 = ["eval", "pendulum", "--checkpoint", str(tmp_path / "sac.zip"), "--episodes", "2"]
    assert main(sb3) == 2 and "--trust" in capsys.readouterr().err  # cloudpickle: only when trusted
    assert main([*sb3, "--trust"]) == 0
    assert json.loads(capsys.readouterr().out)["apply"] == 1


def test_eval_pendulum_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "pendulum", "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["eval", "pendulum", "--checkpoint", str(tmp_path / "none.pt"), "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err
