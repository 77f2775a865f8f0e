"""Print each network's validation distance (cm) per evaluation step from a run's TensorBoard logs.

    python tb_validation_cm.py RUN_DIR      # reads RUN_DIR/tb/*
"""

import glob
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

for d in sorted(glob.glob(sys.argv[1] + "/tb/*")):
    ea = EventAccumulator(d)
    ea.Reload()
    for tag in (t for t in ea.Tags()["scalars"] if t.startswith("eval/score_")):
        points = " ".join(f"{e.step}:{-100 * e.value:.2f}" for e in ea.Scalars(tag))
        print(d.split("/")[-1], tag, points)
