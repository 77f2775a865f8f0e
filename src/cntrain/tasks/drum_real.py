"""The "real world" stand-in of the drum task (paper Section 4.4, Table 6, right column).

The paper played 3 minutes (852 onsets) of a professional drummer on its robot, fed to the
network at 200 ms intervals, and ran onset detection on the recorded audio.  We have no
robot and found no drum recording or MIDI performance shipped by a package on the
registries we can reach, so all three parts are **our** stand-ins:

1. plant mismatch the policy never saw (:func:`real_plant`): time constant, restitution
   and command limit off by the factors in :class:`RealWorld` (each within 20 %), plus
   a 2 ms actuation delay;
2. audio (:func:`render`): 44.1 kHz, a decaying noise burst per onset scaled by its
   loudness, over a noise floor; onsets recovered by ``librosa.onset.onset_detect``
   (:func:`detect`), its fixed latency calibrated once on a click track;
3. a human-like performance (:func:`human_performance`): a drum groove on one drum
   with tempo drift, fills and expressive timing (model in :class:`HumanModel`).
"""

from __future__ import annotations

import dataclasses
import functools
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

from .drum_material import Rhythm
from .drum_plant import DrumConfig, PlantParams

__all__ = ["RealWorld", "HumanModel", "real_plant", "human_performance", "render", "detect",
           "detection_latency_ms"]


@dataclass(frozen=True)
class RealWorld:
    """The stand-in's constants."""

    tau_factor: float = 1.15
    """Motor time constant, relative to the nominal one."""
    restitution_factor: float = 0.85
    """Restitution, relative to the nominal one."""
    u_max_factor: float = 0.9
    """Command limit, relative to the nominal one."""
    delay_ms: int = 2
    """Actuation delay."""
    sample_rate: int = 44_100
    """Audio sample rate (Hz)."""
    burst_decay_ms: float = 25.0
    """Time constant of a hit's noise burst."""
    burst_ms: float = 150.0
    """Length of a hit's noise burst."""
    noise_floor: float = 0.002
    """Standard deviation of the background noise (full-scale hit: amplitude 1)."""
    n_fft: int = 256
    """FFT size of librosa's onset strength (256 samples = 5.8 ms; its default 2048 blurs timing)."""
    hop_length: int = 32
    """Hop of the onset strength and detection (32 samples = 0.73 ms)."""
    seed: int = 7
    """Seeds the audio noise."""


@dataclass(frozen=True)
class HumanModel:
    """A generated human-like groove: eighth notes with sixteenth embellishments."""

    duration_s: float = 180.0
    """Length of the performance (paper: 3 minutes)."""
    bpm: float = 118.0
    """Starting tempo."""
    tempo_walk_bpm: float = 0.4
    """Per-bar standard deviation of the tempo random walk."""
    tempo_range_bpm: float = 8.0
    """The tempo stays within bpm +- this."""
    sixteenth_probability: float = 0.22
    """Chance of an extra sixteenth note after an eighth."""
    rest_probability: float = 0.08
    """Chance that an eighth note is left out."""
    fill_every_bars: int = 4
    """Every this many bars the last beat is a sixteenth-note fill."""
    jitter_ms: float = 7.0
    """Standard deviation of each onset's timing deviation."""
    swing_ms: float = 8.0
    """Sixteenth-note off-beats come this much late (swing)."""
    seed: int = 852
    """Seeds the performance."""


def real_plant(cfg: DrumConfig, world: RealWorld | None = None) -> PlantParams:
    """The mismatched plant of the stand-in."""
    w, p = world or RealWorld(), cfg.plant
    return dataclasses.replace(p, tau_s=p.tau_s * w.tau_factor, u_max=p.u_max * w.u_max_factor,
                               restitution=p.restitution * w.restitution_factor, delay_ms=w.delay_ms)


def human_performance(cfg: DrumConfig, model: HumanModel | None = None) -> Rhythm:
    """The human-like performance: onset times (ms), at least ``min_ioi_ms`` apart."""
    m = model or HumanModel()
    rng = np.random.default_rng(m.seed)
    end = m.duration_s * 1000.0 - cfg.lookahead_ms
    times: list[float] = []
    t, bpm, bar = 500.0, m.bpm, 0
    while t < end:
        beat = 60_000.0 / bpm
        for b in range(4):
            fill = m.fill_every_bars and bar % m.fill_every_bars == m.fill_every_bars - 1 and b == 3
            for s in range(4):  # sixteenth positions of this beat
                on_eighth = s % 2 == 0
                if fill:
                    play = rng.random() < 0.85
                elif on_eighth:
                    play = rng.random() >= m.rest_probability
                else:
                    play = rng.random() < m.sixteenth_probability
                if play:
                    swing = m.swing_ms if s % 2 == 1 else 0.0
                    times.append(t + (b + s / 4) * beat + swing + rng.normal(0.0, m.jitter_ms))
        t += 4 * beat
        bar += 1
        bpm = float(np.clip(bpm + rng.normal(0.0, m.tempo_walk_bpm), m.bpm - m.tempo_range_bpm,
                            m.bpm + m.tempo_range_bpm))
    kept: list[float] = []
    for x in sorted(times):
        if 0 <= x < end and (not kept or x - kept[-1] >= cfg.min_ioi_ms):
            kept.append(x)
    duration = int(np.ceil(m.duration_s * 1000.0 / cfg.window_ms) * cfg.window_ms)
    return Rhythm(np.round(np.asarray(kept), 1), duration)


def render(onsets_ms: np.ndarray, loudness: np.ndarray, duration_ms: float, world: RealWorld | None = None,
           full_scale: float = 30.0) -> np.ndarray:
    """Audio ``[samples]`` (float32): a decaying noise burst per onset, amplitude
    ``loudness / full_scale``, over a noise floor."""
    w = world or RealWorld()
    rng = np.random.default_rng(w.seed)
    n = int(duration_ms / 1000.0 * w.sample_rate)
    audio = rng.normal(0.0, w.noise_floor, n)
    length = int(w.burst_ms / 1000.0 * w.sample_rate)
    envelope = np.exp(-np.arange(length) / (w.burst_decay_ms / 1000.0 * w.sample_rate))
    for t, v in zip(onsets_ms, loudness, strict=True):
        start = int(round(t / 1000.0 * w.sample_rate))
        stop = min(n, start + length)
        if 0 <= start < n:
            burst = envelope[: stop - start] * rng.normal(0.0, 1.0, stop - start)
            audio[start:stop] += (v / full_scale) * burst
    return audio.astype(np.float32)


LIBROSA_LOCK = Path(tempfile.gettempdir()) / "cntrain-librosa-import.lock"
"""The lock file :func:`_librosa` holds while librosa imports (and compiles its caches)."""


@functools.cache
def _librosa() -> ModuleType:
    """``librosa``, imported under an inter-process file lock (once per process).

    Its first import compiles and caches numba gufuncs, and two processes doing that at once
    can leave each other half-written cache files that crash the reader (a segfault; numba
    issue #10128), e.g. two seeds started side by side on a fresh install.  The lock makes
    a second process wait and then load the finished cache.  Platforms without ``fcntl``
    import without it."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        import librosa.onset
        return librosa
    with open(LIBROSA_LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        import librosa.onset  # librosa loads submodules lazily: this one pulls in the gufuncs
    return librosa


def _raw_detect(audio: np.ndarray, world: RealWorld) -> np.ndarray:
    librosa = _librosa()
    with warnings.catch_warnings():  # a short FFT leaves some of the 128 mel bands empty: harmless here
        warnings.filterwarnings("ignore", message="Empty filters detected")
        envelope = librosa.onset.onset_strength(y=audio, sr=world.sample_rate, hop_length=world.hop_length,
                                                n_fft=world.n_fft)
    frames = librosa.onset.onset_detect(onset_envelope=envelope, sr=world.sample_rate,
                                        hop_length=world.hop_length, units="time", backtrack=False)
    return np.asarray(frames, dtype=np.float64) * 1000.0


def detection_latency_ms(world: RealWorld | None = None) -> float:
    """Median delay of the detector on a click track (40 hits, 250-750 ms apart)."""
    w = world or RealWorld()
    rng = np.random.default_rng(0)
    clicks = 300.0 + np.cumsum(rng.uniform(250.0, 750.0, 40))
    found = _raw_detect(render(clicks, np.full(40, 20.0), clicks[-1] + 500.0, w), w)
    if len(found) == 0:
        return 0.0
    nearest = found[np.abs(found[None, :] - clicks[:, None]).argmin(1)]
    return float(np.median(nearest - clicks))


def detect(audio: np.ndarray, world: RealWorld | None = None, latency_ms: float | None = None) -> np.ndarray:
    """Onset times (ms) found by librosa in ``audio``, minus the calibrated latency."""
    w = world or RealWorld()
    lat = detection_latency_ms(w) if latency_ms is None else latency_ms
    return _raw_detect(audio, w) - lat
