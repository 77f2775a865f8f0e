"""The drum task's real-world stand-in: its onset detector, and the file lock that keeps two
processes from compiling librosa's numba caches at once (a race that left corrupt caches and
segfaulted every later run)."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cntrain.tasks import drum_real as real


def test_detector_recovers_rendered_strikes_to_a_millisecond() -> None:
    onsets = np.array([300.0, 610.0, 1000.0, 1450.0, 1800.0])
    audio = real.render(onsets, np.full(5, 20.0), 2300.0)
    found = real.detect(audio)
    assert len(found) == 5
    assert np.abs(found - onsets).max() <= 1.0


def _blocked_on_a_lock(pid: int) -> bool:
    """Whether process ``pid`` waits for a file lock (Linux ``/proc/locks``: waiters are ``->`` lines)."""
    return any("->" in line and f" {pid} " in line for line in Path("/proc/locks").read_text().splitlines())


def test_librosa_import_waits_for_another_process_holding_the_lock() -> None:
    fcntl = pytest.importorskip("fcntl")
    if not Path("/proc/locks").is_file():
        pytest.skip("needs Linux /proc/locks to see a process wait for the lock")
    child = ("from cntrain.tasks.drum_real import _librosa; print('ready', flush=True); "
             "_librosa(); print('imported', flush=True)")
    with open(real.LIBROSA_LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == "ready"
            deadline = time.monotonic() + 120.0  # generous: only a broken lock runs into it
            while not _blocked_on_a_lock(proc.pid):  # the child waits in flock, before importing
                assert proc.poll() is None, "the child finished while the lock was held"
                assert time.monotonic() < deadline, "the child never waited for the lock"
                time.sleep(0.05)
        except BaseException:
            proc.kill()
            raise
    out, _ = proc.communicate(timeout=120)  # the lock is free: the child imports and ends
    assert proc.returncode == 0 and out.strip() == "imported"
