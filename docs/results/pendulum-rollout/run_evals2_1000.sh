#!/bin/bash
# the second grid's pick on the first 1,000 episodes: bash run_evals2_1000.sh SEED...  -> recipe2-sN-1000.json
set -e
for s in "$@"; do
  /usr/bin/time -f "seed $s: %e s" ../../../.venv/bin/cntrain eval pendulum --eval-seed 10000 \
    --checkpoint ../pendulum-energy/e100-s$s/policy.pt --episodes 1000 \
    --rollout --rollout-candidates 256 --rollout-sigma 1.5 > recipe2-s$s-1000.json
done
