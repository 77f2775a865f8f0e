"""The drum task's real-world stand-in: its onset detector, and the file lock that keeps two
processes from compiling librosa's numba caches at once (a race that left corrupt caches and
segfaulted every later run; ``docs/results/librosa-race/``)."""

import subprocess
import sys
import time

import numpy as np
import pytest

from cntrain.tasks import drum_real as real


def test_detector_recovers_rendered_strikes_to_a_millisecond() -> None:
    onsets = np.array([300.0, 610.0, 1000.0, 1450.0, 1800.0])
    audio = real.render(onsets, np.full(5, 20.0), 2300.0)
    found = real.detect(audio)
    assert len(found) == 5
    assert np.abs(found - onsets).max() <= 1.0


def test_librosa_import_waits_for_another_process_holding_the_lock() -> None:
    fcntl = pytest.importorskip("fcntl")
    child = ("from cntrain.tasks.drum_real import _librosa; print('ready', flush=True); "
             "_librosa(); print('imported', flush=True)")
    with open(real.LIBROSA_LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(5.0)  # an unlocked import of the cached librosa took 1.6 s here
        assert proc.poll() is None, "the child imported librosa while the lock was held"
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0 and out.strip() == "imported"
