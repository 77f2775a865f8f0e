"""Fault injection on checkpoints: files that would run code, damaged bytes, a kill -9 in the middle
of a save, and a network whose class lived in another process's ``__main__``."""

import base64
import fcntl
import hashlib
import io
import json
import os
import pickle
import random
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch
from torch import nn

import cntrain
from cntrain.cli import main
from cntrain.core import checkpoint
from cntrain.core.checkpoint import CheckpointError


class Evil:
    """Unpickling it creates the folder ``marker`` (a harmless stand-in for any code)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.makedirs, (self.marker,))


def critic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return -(y - x).abs().sum(-1)


def sampler(b: int, g: torch.Generator) -> torch.Tensor:
    return torch.rand(b, 1, generator=g)


def trainer(**kw: object) -> cntrain.CollaborativeTrainer:
    return cntrain.CollaborativeTrainer(lambda: cntrain.mlp(1, [4], 1), critic, batch_size=8, quiet=True,
                                        **kw)  # type: ignore[arg-type]


def evil_files(tmp_path: Path, marker: Path) -> list[Path]:
    """A bare malicious pickle, one dressed as an old cntrain checkpoint, and a format-2 file whose
    (correctly hashed) payload pickles the object: none may run."""
    torch.save(Evil(marker), tmp_path / "bare.pt")
    torch.save({"format": "cntrain-checkpoint", "version": 1, "inference": Evil(marker),
                "ensemble": {}, "optimizer": {}}, tmp_path / "old.pt")
    buf = io.BytesIO()
    torch.save({"tensors": [], "raw": {"optimizer": Evil(marker)}}, buf)
    payload = buf.getvalue()
    head = json.dumps({"format": "cntrain-checkpoint", "version": 2, "kind": "pendulum", "holds": "trainer",
                       "payload_bytes": len(payload)}).encode()
    body = head + b"\n" + payload
    digest = hashlib.sha256(body).hexdigest().encode()
    (tmp_path / "v2.pt").write_bytes(checkpoint.MAGIC + digest + b"\n" + body)
    return [tmp_path / "bare.pt", tmp_path / "old.pt", tmp_path / "v2.pt"]


def test_a_malicious_pickle_never_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "PWNED"
    files = evil_files(tmp_path, marker)
    torch.load(files[0], weights_only=False)  # the file really runs code when unpickled...
    assert marker.is_dir()
    marker.rmdir()
    for f in files:  # ...and no way of loading it in cntrain does
        with pytest.raises(CheckpointError):
            cntrain.load(f)
        with pytest.raises(CheckpointError):
            trainer().restore(f)
        with pytest.raises(CheckpointError):
            trainer().init_from(f)
        assert main(["eval", "pendulum", "--checkpoint", str(f), "--episodes", "1"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("cntrain: error: ") and err.count("\n") == 1
        targets = tmp_path / "t.csv"
        targets.write_text("0.5,0.1,0.4\n")
        assert main(["ik", "solve", "--checkpoint", str(f), "--targets", str(targets)]) == 2
        assert main(["bench", "ik", "--checkpoint", str(f), "--n-targets", "5", "--repeats", "1"]) == 2
        capsys.readouterr()
        assert not marker.exists(), f
    with pytest.raises(CheckpointError, match="cntrain convert OLD NEW --trust"):
        cntrain.load(files[1])


def test_a_malicious_sb3_zip_runs_only_with_trust(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "PWNED"
    evil = base64.b64encode(pickle.dumps(Evil(marker))).decode()
    with zipfile.ZipFile(tmp_path / "ddpg.zip", "w") as z:  # what SB3 reads first: "data", cloudpickled items
        z.writestr("data", json.dumps({"policy_class": {":type:": "x", ":serialized:": evil}}))
    code = main(["eval", "pendulum", "--checkpoint", str(tmp_path / "ddpg.zip"), "--episodes", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "--trust" in err and "cloudpickle" in err and err.count("\n") == 1
    assert not marker.exists()
    from cntrain.baselines.sb3 import load_sb3

    with pytest.raises(ValueError, match="trust"):
        load_sb3(tmp_path / "ddpg.zip")
    assert not marker.exists()
    with pytest.raises(ValueError):  # trusted: SB3 unpickles it (so the file above is a real attack)
        load_sb3(tmp_path / "ddpg.zip", trust=True)
    assert marker.is_dir()


def test_random_corruptions_never_load_silently(tmp_path: Path) -> None:
    t = trainer(selection="best")
    t.fit(sampler, max_steps=6, val_inputs=torch.rand(16, 1, generator=torch.Generator().manual_seed(1)),
          eval_every=3)
    good = tmp_path / "good.pt"
    t.save(good)
    data = good.read_bytes()
    reference = {k: v.clone() for k, v in cntrain.load(good).state_dict().items()}
    rng = random.Random(28)
    bad = tmp_path / "bad.pt"
    outcomes = {"refused": 0, "identical": 0}
    for _ in range(300):
        b = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] ^= rng.randint(1, 255)  # always a different byte
        bad.write_bytes(bytes(b))
        for read in (lambda: cntrain.load(bad).state_dict(), lambda: trainer(selection="best").restore(bad)):
            try:
                got = read()
            except CheckpointError:
                outcomes["refused"] += 1
                continue
            # a load that succeeds must give exactly the saved tensors (with the hash it never does)
            assert isinstance(got, dict) and set(got) == set(reference)
            assert all(torch.equal(got[k], reference[k]) for k in reference)
            outcomes["identical"] += 1
    assert outcomes == {"refused": 600, "identical": 0}
    for cut in (0, 10, len(data) // 2, len(data) - 1):  # truncations too
        bad.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="truncated|not a cntrain checkpoint"):
            cntrain.load(bad)


CHILD_SAVES = r'''
import os, sys, time
import torch
from cntrain.core import checkpoint
import cntrain

path, where = sys.argv[1], sys.argv[2]
net = cntrain.mlp(3, [64], 2)
for i in range(1, 5):
    if i == 4:  # the 4th save stops inside the save (written, not yet on disk), where the parent kills it
        real = getattr(os, where)

        def stuck(*args, **kwargs):
            print("stuck", flush=True)
            time.sleep(300)

        setattr(os, where, stuck)
    with torch.no_grad():
        net[0].bias.fill_(float(i))
    checkpoint.save_network(path, net, i=i)
    print("saved", i, flush=True)
'''


def test_kill_9_during_a_save(tmp_path: Path) -> None:
    path = tmp_path / "ck.pt"
    (tmp_path / ".other.pt.abc123.tmp").write_text("another file's temp")
    (tmp_path / ".ck.pt.notes").write_text("not a temp file")
    proc = subprocess.Popen([sys.executable, "-c", CHILD_SAVES, str(path), "fsync"], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:  # blocks until the child is stuck inside its 4th save
        lines.append(line.strip())
        if line.startswith("stuck"):
            break
    proc.kill()  # SIGKILL
    proc.wait(timeout=30)
    assert lines == ["saved 1", "saved 2", "saved 3", "stuck"]
    orphans = sorted(p.name for p in tmp_path.glob(".ck.pt.*.tmp"))
    assert len(orphans) == 1  # the killed save's temp file
    ck = checkpoint.read_checkpoint(path)  # the last complete save loads, the orphan is ignored
    assert ck["i"] == 3 and bool((ck["inference"][0].bias == 3.0).all())
    live = tmp_path / ".ck.pt.live42.tmp"  # a save still in progress (it holds the lock) stays
    with live.open("wb") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        checkpoint.save_network(path, cntrain.mlp(3, [64], 2), i=5)  # the next save cleans up after it
    assert checkpoint.read_checkpoint(path)["i"] == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == [".ck.pt.live42.tmp", ".ck.pt.notes",
                                                          ".other.pt.abc123.tmp", "ck.pt"]


CHILD_MAIN = r'''
import sys
import torch
from torch import nn
import cntrain

class Mine(nn.Module):
    def __init__(self):
        super().__init__()
        self.a, self.b = nn.Linear(3, 5), nn.Linear(5, 2)

    def forward(self, x):
        return self.b(torch.relu(self.a(x)))

torch.manual_seed(0)
net = Mine()
x = torch.linspace(-1, 1, 12).reshape(4, 3)
cntrain.save_network(sys.argv[1], net, expected=net(x).tolist())
t = cntrain.CollaborativeTrainer(Mine, lambda x, y: -y.abs().sum(-1), batch_size=8, quiet=True)
t.fit(lambda b, g: torch.rand(b, 3, generator=g), max_steps=4, val_inputs=x, eval_every=2)
t.save(sys.argv[2])
'''


class Mine(nn.Module):
    """The same architecture as the child's ``__main__.Mine``, defined elsewhere."""

    def __init__(self) -> None:
        super().__init__()
        self.a, self.b = nn.Linear(3, 5), nn.Linear(5, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.b(torch.relu(self.a(x)))
        return out


def test_a_network_of_another_processs_main_loads_with_model(tmp_path: Path) -> None:
    net_path, run_path = tmp_path / "net.pt", tmp_path / "run.pt"
    subprocess.run([sys.executable, "-c", CHILD_MAIN, str(net_path), str(run_path)], check=True)
    with pytest.raises(CheckpointError, match=r"__main__\.Mine.*model="):
        cntrain.load(net_path)
    net = cntrain.load(net_path, model=Mine)
    x = torch.linspace(-1, 1, 12).reshape(4, 3)
    assert torch.equal(net(x), torch.tensor(checkpoint.read_checkpoint(net_path)["expected"]))
    with pytest.raises(CheckpointError, match="does not fit model="):
        cntrain.load(net_path, model=lambda: nn.Linear(3, 2))
    t = cntrain.CollaborativeTrainer(Mine, lambda x, y: -y.abs().sum(-1), batch_size=8, quiet=True)
    t.restore(run_path)  # a trainer's state needs no class at all
    assert t.step == 4 and len(t.kept().networks) == 3


def test_trainer_task_must_be_plain_data(tmp_path: Path) -> None:
    t = trainer(task={"kind": "mine", "fn": print})
    with pytest.raises(ValueError, match=r"task=.*plain data"):
        t.save(tmp_path / "a.pt")
    t = trainer(task={"kind": "mine", "sizes": (1, 2)})
    t.save(tmp_path / "a.pt")
    assert checkpoint.read_checkpoint(tmp_path / "a.pt")["kind"] == "mine"
    with pytest.raises(CheckpointError, match="is a mine checkpoint, not other"):
        trainer(task={"kind": "other"}).restore(tmp_path / "a.pt")
