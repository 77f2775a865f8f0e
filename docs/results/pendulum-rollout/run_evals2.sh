#!/bin/bash
# the second grid's pick on the 100 evaluation episodes: bash run_evals2.sh SEED...  -> recipe2-sN-100.json
set -e
for s in "$@"; do
  /usr/bin/time -f "seed $s: %e s" ../../../.venv/bin/cntrain eval pendulum --eval-seed 10000 \
    --checkpoint ../pendulum-energy/e100-s$s/policy.pt --episodes 100 \
    --rollout --rollout-candidates 256 --rollout-sigma 1.5 > recipe2-s$s-100.json
done
