"""Bad files and flags given to ``cntrain eval pendulum``, ``cntrain ik solve``, ``cntrain bench ik``
and ``cntrain convert``: exit status 2 and one line naming the problem, before any episode or solve."""

import random
from pathlib import Path

import pytest
import torch
from torch import nn

import cntrain
from cntrain.cli import main
from cntrain.tasks import ik, pendulum
from cntrain.tasks.kinematics import sawyer


class Own(nn.Module):
    """A user's module: no spec in cntrain."""

    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(3, 25)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.lin(x)
        return out


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    torch.manual_seed(0)
    chain = sawyer()
    ik_task = {"kind": "ik", "chain": chain.to_dict()}
    cntrain.save_network(d / "pendulum.pt", pendulum.make_policy(hidden=(4,)), kind="pendulum")
    cntrain.save_network(d / "ik.pt", ik.make_network(chain, (4,)), task=ik_task)
    cntrain.save_network(d / "wide_pendulum.pt", cntrain.mlp(4, [4], 25), kind="pendulum")
    cntrain.save_network(d / "wide_ik.pt", cntrain.mlp(5, [4], 7), task=ik_task)
    cntrain.save_network(d / "short_ik.pt", cntrain.mlp(3, [4], 2), task=ik_task)
    cntrain.save_network(d / "own.pt", Own(), kind="pendulum")
    (d / "zeros.pt").write_bytes(bytes(4096))
    (d / "random.pt").write_bytes(random.Random(7).randbytes(4096))
    (d / "empty.pt").write_bytes(b"")
    (d / "text.pt").write_text("hello\n")
    data = (d / "pendulum.pt").read_bytes()
    (d / "cut.pt").write_bytes(data[: len(data) // 2])
    torch.save({"format": "cntrain-checkpoint", "version": 1, "inference": pendulum.make_policy(hidden=(4,))},
               d / "old.pt")
    (d / "folder.pt").mkdir()
    (d / "binary.urdf").write_bytes(bytes(range(256)) * 4)
    (d / "targets.csv").write_text("0.5,0.1,0.4\n")
    return {p.name: p for p in d.iterdir()}


def one_line_error(capsys: pytest.CaptureFixture[str], code: int, *needles: str) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("cntrain: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


@pytest.mark.parametrize("name, needle", [
    ("zeros.pt", "not a cntrain checkpoint"), ("random.pt", "not a cntrain checkpoint"),
    ("empty.pt", "not a cntrain checkpoint"), ("text.pt", "not a cntrain checkpoint"),
    ("cut.pt", "truncated"), ("old.pt", "cntrain convert OLD NEW --trust"), ("folder.pt", "not a file"),
    ("ik.pt", "is a ik checkpoint, not pendulum"), ("wide_pendulum.pt", "does not take 3 inputs"),
    ("own.pt", "model="), ("missing.pt", "does not exist"),
])
def test_eval_pendulum_refuses_bad_checkpoints(files: dict[str, Path], capsys: pytest.CaptureFixture[str],
                                               name: str, needle: str) -> None:
    path = files.get(name, files["zeros.pt"].parent / name)
    code = main(["eval", "pendulum", "--checkpoint", str(path), "--episodes", "1"])
    one_line_error(capsys, code, needle)


@pytest.mark.parametrize("flags, needle", [
    (["--eval-seed", "-5"], "--eval-seed"), (["--episodes", "0"], "--episodes"),
    (["--apply", "0"], "--apply"),
])
def test_eval_pendulum_refuses_bad_flags(files: dict[str, Path], capsys: pytest.CaptureFixture[str],
                                         flags: list[str], needle: str) -> None:
    code = main(["eval", "pendulum", "--checkpoint", str(files["pendulum.pt"]), *flags])
    one_line_error(capsys, code, needle)


@pytest.mark.parametrize("command", [["ik", "solve"], ["bench", "ik"]])
@pytest.mark.parametrize("name, extra, needle", [
    ("zeros.pt", [], "not a cntrain checkpoint"), ("random.pt", [], "not a cntrain checkpoint"),
    ("cut.pt", [], "truncated"), ("old.pt", [], "--trust"),
    ("pendulum.pt", [], "is a pendulum checkpoint, not ik"), ("wide_ik.pt", [], "does not take 3 inputs"),
    ("short_ik.pt", [], "not [1, 7]"), ("ik.pt", ["--urdf", "binary.urdf", "--ee", "tip"], "--urdf"),
    ("ik.pt", ["--urdf", "folder.pt", "--ee", "tip"], "not a file"),
])
def test_ik_commands_refuse_bad_files(files: dict[str, Path], capsys: pytest.CaptureFixture[str],
                                      command: list[str], name: str, extra: list[str], needle: str) -> None:
    extra = [str(files[e]) if e in files else e for e in extra]
    args = ["--targets", str(files["targets.csv"])] if command == ["ik", "solve"] else ["--n-targets", "5"]
    code = main([*command, "--checkpoint", str(files[name]), *args, *extra])
    one_line_error(capsys, code, needle)


def test_ik_solve_refuses_a_binary_targets_file(files: dict[str, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "t.csv").write_bytes(bytes(range(256)))
    code = main(["ik", "solve", "--checkpoint", str(files["ik.pt"]), "--targets", str(tmp_path / "t.csv")])
    one_line_error(capsys, code, "targets file", "not a text")


def test_convert_needs_trust_then_the_file_evaluates(files: dict[str, Path], tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    new = tmp_path / "new.pt"
    one_line_error(capsys, main(["convert", str(files["old.pt"]), str(new)]), "--trust")
    assert not new.exists()
    one_line_error(capsys, main(["convert", str(files["zeros.pt"]), str(new), "--trust"]), "cannot be read")
    assert main(["convert", str(files["old.pt"]), str(new), "--trust"]) == 0
    assert "a network checkpoint" in capsys.readouterr().err
    assert main(["eval", "pendulum", "--checkpoint", str(new), "--episodes", "1"]) == 0
