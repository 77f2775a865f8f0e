"""Bad inputs are refused before the first training step, with a message naming the argument
(library: ``ValueError``; command line: exit 2 and nothing trained)."""

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

import cntrain
from cntrain.cli import main
from cntrain.core.critic import CriticError

X_VAL = torch.linspace(-1, 1, 65).unsqueeze(1)


class Counting:
    """A critic and a sampler that count their calls (no call: no training step ran)."""

    def __init__(self) -> None:
        self.critic_calls = self.sampler_calls = 0

    def critic(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        self.critic_calls += 1
        return -(y - torch.sin(3 * x)).abs().sum(-1)

    def sampler(self, b: int, g: torch.Generator) -> torch.Tensor:
        self.sampler_calls += 1
        return torch.rand(b, 1, generator=g) * 2 - 1


def make(c: Counting, **kw: object) -> cntrain.CollaborativeTrainer:
    args: dict = dict(model=lambda: cntrain.mlp(1, [8], 1), critic=c.critic, batch_size=16, quiet=True)
    return cntrain.CollaborativeTrainer(**{**args, **kw})


@pytest.fixture(autouse=True)
def fast() -> Iterator[None]:
    """Every case fails within seconds: before training, not after it."""
    t0 = time.perf_counter()
    yield
    assert time.perf_counter() - t0 < 20


@pytest.mark.parametrize("kw, flag", [
    ({"seed": 0.5}, "seed"), ({"seed": True}, "seed"), ({"seed": -1}, "seed"), ({"seed": 2**63}, "seed"),
    ({"collapse_fraction": math.nan}, "collapse_fraction"), ({"collapse_fraction": 0.0}, "collapse_fraction"),
    ({"collapse_fraction": 1.5}, "collapse_fraction"),
    ({"device": "cuda:99"}, "device"), ({"device": "no-such-device"}, "device"),
])
def test_bad_trainer_arguments_are_refused_naming_them(kw: dict, flag: str) -> None:
    with pytest.raises(ValueError, match=flag):
        make(Counting(), **kw)


def test_the_largest_seed_is_accepted() -> None:
    assert make(Counting(), seed=2**63 - 1).seed == 2**63 - 1


def test_an_unwritable_checkpoint_folder_is_found_before_the_first_batch(tmp_path: Path) -> None:
    c = Counting()
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(ValueError, match="checkpoint_path"):  # works as root too: the folder is a file
        make(c).fit(c.sampler, 50, X_VAL, checkpoint_path=tmp_path / "a_file" / "ck.pt")
    with pytest.raises(ValueError, match="checkpoint_path .* is a folder"):
        make(c).fit(c.sampler, 50, X_VAL, checkpoint_path=tmp_path)
    assert c.sampler_calls == c.critic_calls == 0
    make(c).fit(c.sampler, 2, X_VAL, checkpoint_path=tmp_path / "new" / "ck.pt")  # made, as before
    assert (tmp_path / "new" / "ck.pt").is_file() and not list((tmp_path / "new").glob(".*probe*"))


@pytest.mark.parametrize("val, match", [
    (torch.cat([X_VAL, torch.tensor([[math.nan]])]), "val_inputs holds 1 non-finite"),
    (torch.zeros(10, 2), r"val_inputs rows have shape \(2,\) but the sampler gives rows of shape \(1,\)"),
])
def test_bad_val_inputs_are_found_before_any_step(val: torch.Tensor, match: str) -> None:
    c = Counting()
    t = make(c)
    with pytest.raises(ValueError, match=match):
        t.fit(c.sampler, 50, val, eval_every=10)
    assert t.step == 0 and c.critic_calls == 0


@pytest.mark.parametrize("backend", ["loop", "vmap", "fused"])
def test_a_sampler_the_networks_do_not_accept_is_found_before_any_step(backend: str) -> None:
    c = Counting()
    t = make(c, model=lambda: cntrain.mlp(3, [8], 1), backend=backend)
    with pytest.raises(ValueError, match="networks do not accept the sampler's rows of shape"):
        t.fit(c.sampler, 50, X_VAL)
    assert t.step == 0 and c.critic_calls == 0


def test_integer_scores_stop_training_at_the_first_step() -> None:
    c = Counting()
    t = make(c, critic=lambda x, y: torch.zeros(y.shape[:2], dtype=torch.int64))
    with pytest.raises(CriticError, match="dtype torch.int64; return float scores"):
        t.fit(c.sampler, 50, X_VAL)
    assert t.step == 0


@pytest.mark.parametrize("backend", ["loop", "vmap", "fused"])
def test_a_critic_writing_into_its_arguments_cannot_change_training(backend: str) -> None:
    c = Counting()

    def vandal(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        scores = c.critic(x, y)
        y.mul_(0.0).add_(7.0)  # in place: into the outputs the ranking losses use
        x.zero_()
        return scores

    runs = [make(c, critic=critic, backend=backend, seed=1).fit(c.sampler, 30, X_VAL, eval_every=10)
            for critic in (c.critic, vandal)]
    clean, vandalised = (r.networks[0].state_dict() for r in runs)
    assert all(torch.equal(clean[k], vandalised[k]) for k in clean)


# -- the command line: exit 2, nothing trained ---------------------------------------------------


def _reproduce(name: str, out: Path, *flags: str) -> int:
    pytest.importorskip("tyro")
    return main(["reproduce", name, "--budget", "quick", "--quiet", "--out", str(out), *flags])


@pytest.mark.parametrize("name, flags, message", [
    ("pendulum", ["--eval-seed", "-1"], "--eval-seed must be an integer >= 0"),
    ("pendulum", ["--eval-seed", str(2**32 - 50), "--episodes", "100"], "--eval-seed must be"),
    ("griewank", ["--seed", "-1"], "--seed must be"),
    ("griewank", ["--seed", str(2**32 - 1), "--seeds", "2"], "--seed must be"),
    ("fk", ["--seed", "-3"], "--seed must be"),
    ("ik", ["--seed", "-3"], "--seed must be"),
])
def test_bad_seeds_exit_2_before_any_output(name: str, flags: list[str], message: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    if name == "pendulum":
        pytest.importorskip("gymnasium")
    assert _reproduce(name, tmp_path / "out", *flags) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_a_binary_urdf_exits_2_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    urdf = tmp_path / "robot.urdf"
    urdf.write_bytes(bytes(range(256)) * 4)
    assert _reproduce("fk", tmp_path / "out", "--urdf", str(urdf), "--ee", "hand") == 2
    err = capsys.readouterr().err
    assert str(urdf) in err and "--urdf" in err and not (tmp_path / "out").exists()


def test_overwrite_never_deletes_a_folder_cntrain_did_not_write(tmp_path: Path) -> None:
    v = tmp_path / "v"
    v.mkdir()
    (v / "thesis.tex").write_text("x")
    assert _reproduce("griewank", v, "--overwrite") == 2
    assert [p.name for p in v.iterdir()] == ["thesis.tex"] and (v / "thesis.tex").read_text() == "x"


def _cntrain_folder(out: Path, **config: object) -> None:
    """An output folder as a run interrupted before its first checkpoint leaves it."""
    from cntrain.experiments import common, griewank

    out.mkdir()
    (out / common.MARKER).write_text("")
    common.write_json(out / "config.json", griewank.config_for("quick", out=out, quiet=True, **config))


def test_resume_without_a_checkpoint_refuses_instead_of_starting_fresh(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    _cntrain_folder(out)
    assert _reproduce("griewank", out, "--resume") == 2
    assert "nothing to resume" in capsys.readouterr().err and not (out / "checkpoints").exists()
    assert _reproduce("griewank", tmp_path / "never", "--resume") == 2
    assert not (tmp_path / "never").exists()


def test_a_refused_resume_leaves_config_json_as_it_was(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    _cntrain_folder(out)
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "cnt_seed0.pt").write_bytes(b"")
    before = (out / "config.json").read_bytes()
    assert _reproduce("griewank", out, "--resume", "--lr", "0.05", "--max-steps", "7") == 2
    err = capsys.readouterr().err
    assert "--lr (was 0.001, now 0.05)" in err and "--max-steps" in err and "--quiet" not in err
    assert (out / "config.json").read_bytes() == before
    assert json.loads(before)["lr"] == 0.001


@pytest.mark.parametrize("content, message", [
    (None, "is a folder"),
    ("100\n1e12\n", "line 2: onset time 1e+12 ms is beyond the longest rhythm"),
    ("# only a comment\n\n", "holds no onset times"),
])
def test_bad_rhythm_files_exit_2_before_any_output(content: str | None, message: str, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    rhythm = tmp_path / "rhythm.txt"
    if content is None:
        rhythm.mkdir()
    else:
        rhythm.write_text(content)
    assert _reproduce("drum", tmp_path / "out", "--rhythm-file", str(rhythm)) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "out").exists()
