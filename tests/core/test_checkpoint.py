from pathlib import Path

import pytest
import torch
from torch import nn

import cntrain
from cntrain.core import checkpoint
from cntrain.nets import Affine, build_module, mlp, module_spec


def test_failed_write_keeps_old_file_and_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "ck.pt"
    checkpoint.save_network(path, mlp(1, [3], 1), v=1)

    def broken_save(obj: object, f: object) -> None:
        f.write(b"half a file")  # type: ignore[attr-defined]
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.save_network(path, mlp(1, [3], 1), v=2)
    monkeypatch.undo()
    assert checkpoint.read_checkpoint(path)["v"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]


def test_other_versions_and_old_pickles_are_refused_by_name(tmp_path: Path) -> None:
    (tmp_path / "new.pt").write_bytes(b"CNTRAIN-CHECKPOINT 99\n" + b"0" * 64 + b"\n{}\n")
    with pytest.raises(checkpoint.CheckpointError, match="version '99'"):
        checkpoint.read_checkpoint(tmp_path / "new.pt")
    torch.save({"format": checkpoint.FORMAT, "version": 1, "inference": mlp(1, [2], 1)}, tmp_path / "old.pt")
    with pytest.raises(checkpoint.CheckpointError, match="cntrain convert OLD NEW --trust"):
        checkpoint.read_checkpoint(tmp_path / "old.pt")


def test_convert_needs_trust_and_gives_the_same_network(tmp_path: Path) -> None:
    net = mlp(3, [4], 2)
    torch.save({"format": checkpoint.FORMAT, "version": 1, "inference": net, "history": {"a": [1]}},
               tmp_path / "old.pt")
    with pytest.raises(checkpoint.CheckpointError, match="--trust"):
        checkpoint.convert(tmp_path / "old.pt", tmp_path / "new.pt")
    assert not (tmp_path / "new.pt").exists()
    assert checkpoint.convert(tmp_path / "old.pt", tmp_path / "new.pt", trust=True) == "network"
    x = torch.randn(4, 3)
    assert torch.equal(cntrain.load(tmp_path / "new.pt")(x), net(x))
    assert checkpoint.read_checkpoint(tmp_path / "new.pt")["history"] == {"a": [1]}


def test_convert_a_version_1_trainer_checkpoint_then_resume(tmp_path: Path) -> None:
    def make() -> cntrain.CollaborativeTrainer:
        return cntrain.CollaborativeTrainer(lambda: mlp(1, [4], 1), lambda x, y: -(y - x).abs().sum(-1),
                                            batch_size=8, quiet=True)

    def sample(b: int, g: torch.Generator) -> torch.Tensor:
        return torch.rand(b, 1, generator=g)

    x_val = torch.rand(16, 1, generator=torch.Generator().manual_seed(3))
    t = make()
    t.fit(sample, max_steps=4, val_inputs=x_val, eval_every=2)
    newer = ("distance", "explore_sigma", "explore_samples")
    config = {k: v for k, v in t.config().items() if k not in newer}
    torch.save({"format": checkpoint.FORMAT, "version": 1, "config": config,  # what version 1 wrote
                "ensemble": t.ensemble.state_dict(), "optimizer": t.opt.state_dict(),
                "rng": {"data": t.gen.get_state(), "torch": torch.get_rng_state()},
                "state": t.state.to_dict(),
                "inference": t.kept().network, "chosen": t.kept().chosen, "task": None}, tmp_path / "old.pt")
    assert checkpoint.convert(tmp_path / "old.pt", tmp_path / "new.pt", trust=True) == "trainer"
    with pytest.raises(checkpoint.CheckpointError, match="already in format 2"):
        checkpoint.convert(tmp_path / "new.pt", tmp_path / "again.pt", trust=True)
    resumed = make()
    resumed.restore(tmp_path / "new.pt")
    a = t.fit(sample, max_steps=8, val_inputs=x_val, eval_every=2)
    b = resumed.fit(sample, max_steps=8, val_inputs=x_val, eval_every=2)
    assert (a.history.val_score, a.history.train_loss) == (b.history.val_score, b.history.train_loss)
    for na, nb in zip(a.networks, b.networks, strict=True):
        sa, sb = na.state_dict(), nb.state_dict()
        assert set(sa) == set(sb) and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_specs_rebuild_cntrain_layers_exactly() -> None:
    net = nn.Sequential(Affine(2.0), *mlp(1, [5, 5], 2), nn.Tanh(), Affine([1.0, 2.0], [0.5, -0.5]))
    spec = module_spec(net)
    assert spec is not None and spec["type"] == "Sequential" and spec["layers"][0] == {
        "type": "Affine", "scale": 2.0, "shift": 0.0}
    again = build_module(spec)
    again.load_state_dict(net.state_dict())
    x = torch.randn(7, 1)
    assert torch.equal(again(x), net(x))
    with pytest.raises(ValueError, match="unknown network type"):
        build_module({"type": "os.system"})


def test_plain_data_only(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"plain data only.*object"):
        checkpoint.save_network(tmp_path / "a.pt", mlp(1, [2], 1), config={"x": object()})
    with pytest.raises(ValueError, match="string keys"):
        checkpoint.save_network(tmp_path / "a.pt", mlp(1, [2], 1), config={1: 2})
    checkpoint.save_network(tmp_path / "a.pt", mlp(1, [2], 1), out=tmp_path, sizes=(1, 2))
    ck = checkpoint.read_checkpoint(tmp_path / "a.pt")
    assert ck["out"] == str(tmp_path) and ck["sizes"] == [1, 2]


def test_kind_is_checked(tmp_path: Path) -> None:
    checkpoint.save_network(tmp_path / "ik.pt", mlp(3, [2], 7), kind="ik")
    assert checkpoint.read_checkpoint(tmp_path / "ik.pt")["kind"] == "ik"
    cntrain.load(tmp_path / "ik.pt", kind="ik")
    with pytest.raises(checkpoint.CheckpointError, match="is a ik checkpoint, not pendulum"):
        cntrain.load(tmp_path / "ik.pt", kind="pendulum")
    checkpoint.save_network(tmp_path / "ik2.pt", mlp(3, [2], 7), task={"kind": "ik"})  # kind from task
    assert checkpoint.read_checkpoint(tmp_path / "ik2.pt")["kind"] == "ik"


def test_atomic_text(tmp_path: Path) -> None:
    checkpoint.atomic_write_text(tmp_path / "sub" / "a.txt", "hello")
    assert (tmp_path / "sub" / "a.txt").read_text() == "hello"


def test_written_files_are_readable_by_others(tmp_path: Path) -> None:
    checkpoint.atomic_write_text(tmp_path / "r.json", "{}")
    assert (tmp_path / "r.json").stat().st_mode & 0o044 == 0o044
