"""Ctrl-C: a real SIGINT to a training process, resumed in another, gives the uninterrupted run."""

import subprocess
import sys
import time
from pathlib import Path

import torch

CHILD = r'''
import signal, sys, time
from pathlib import Path
import torch
import cntrain

torch.set_num_threads(1)
mode, out = sys.argv[1], Path(sys.argv[2])
STOP_IN = 27  # the SIGINT arrives while step 27 draws its batch: not an evaluation step

def critic(x, y):
    return -(y - torch.sin(3 * x)).abs().sum(-1)

calls = [0]

def sampler(b, g):
    calls[0] += 1
    if mode == "interrupt" and calls[0] == STOP_IN:
        handled = []
        trainers = signal.getsignal(signal.SIGINT)  # the trainer's handler, installed by fit
        def noting(signum, frame):
            trainers(signum, frame)
            handled.append(True)
        signal.signal(signal.SIGINT, noting)
        (out / "ready").write_text("waiting for SIGINT")
        deadline = time.monotonic() + 60
        while not handled and time.monotonic() < deadline:
            time.sleep(0.01)
        signal.signal(signal.SIGINT, trainers)
    return torch.rand(b, 1, generator=g) * 2 - 1

def make():
    return cntrain.CollaborativeTrainer(lambda: cntrain.mlp(1, [16, 16], 1), critic, lr=3e-3,
                                        batch_size=32, seed=3, quiet=True)

X_VAL = torch.linspace(-1, 1, 65).unsqueeze(1)
FIT = dict(max_steps=60, val_inputs=X_VAL, eval_every=10, patience=None, checkpoint_every=10)

def record(t, r):
    h = r.history
    return {"final": {k: v.clone() for k, v in t.ensemble.stacked_state().items()},
            "kept": {k: v.clone() for k, v in t.state.best_params.items()},
            "history": {"step": h.step, "val_score": h.val_score, "train_loss": h.train_loss, "lr": h.lr},
            "steps": r.steps, "stop": r.stop_reason, "chosen": r.chosen, "best_val": r.best_val}

if mode == "interrupt":
    t = make()
    r = t.fit(sampler, checkpoint_path=out / "ck.pt", **FIT)
    torch.save(record(t, r), out / "interrupted.pt")
else:  # resume the interrupted run, then an uninterrupted one for comparison
    t = make()
    t.restore(out / "ck.pt")
    torch.save(record(t, t.fit(sampler, **FIT)), out / "resumed.pt")
    t = make()
    torch.save(record(t, t.fit(sampler, **FIT)), out / "straight.pt")
'''


def _child(tmp_path: Path, mode: str) -> subprocess.Popen[bytes]:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    return subprocess.Popen([sys.executable, str(script), mode, str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _equal(a: object, b: object) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return a == b


def test_sigint_saves_the_last_step_without_an_extra_evaluation_and_resumes_bit_for_bit(
        tmp_path: Path) -> None:
    import signal

    proc = _child(tmp_path, "interrupt")
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "ready").exists():  # the child waits for the signal: no race
            assert proc.poll() is None, proc.communicate()[0].decode()
            assert time.monotonic() < deadline, "the child never reached step 27"
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        log = proc.communicate(timeout=60)[0].decode()
    finally:
        proc.kill()
    assert proc.returncode == 0, log
    cut = torch.load(tmp_path / "interrupted.pt", weights_only=True)
    assert cut["stop"] == "interrupted" and cut["steps"] == 27
    assert cut["history"]["step"] == [10, 20]  # no evaluation added at step 27

    proc = _child(tmp_path, "resume")
    log = proc.communicate(timeout=120)[0].decode()
    assert proc.returncode == 0, log
    resumed, straight = (torch.load(tmp_path / f"{n}.pt", weights_only=True) for n in ("resumed", "straight"))
    assert straight["history"]["step"] == [10, 20, 30, 40, 50, 60] and straight["stop"] == "max_steps"
    for part in ("final", "kept", "history", "steps", "stop", "chosen", "best_val"):
        assert _equal(resumed[part], straight[part]), part
