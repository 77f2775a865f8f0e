"""Peak and last robust-validation score (theta_1's curve in results.json) of drum runs.

    python docs/results/drum-explore/curves.py DIR [DIR ...]
"""
import json
import sys

for d in sys.argv[1:]:
    r = json.load(open(f"{d}/results.json"))
    samples, scores = r["curves"]["theta1"]
    best = max(range(len(scores)), key=scores.__getitem__)
    print(f"{d}: peak {scores[best]:.3f} at step {samples[best] // r['config']['batch_size']}, "
          f"last {scores[-1]:.3f} (step {samples[-1] // r['config']['batch_size']})")
