"""Run the stand-in's onset detector once (librosa imported under cntrain's file lock)."""
from cntrain.tasks.drum_real import detection_latency_ms

print(detection_latency_ms())
