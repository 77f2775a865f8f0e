"""The same, with librosa imported plainly (as before the lock)."""
import cntrain.tasks.drum_real as dr


def plain():  # type: ignore[no-untyped-def]
    import librosa.onset
    return librosa


dr._librosa = plain
print(dr.detection_latency_ms())
