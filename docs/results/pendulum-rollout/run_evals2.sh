#!/bin/bash
# the second grid's pick (K 256, sigma 1.5) around the recipe's chosen networks:
#   bash run_evals2.sh EPISODES SEED...  -> recipe2-sN-100.json (EPISODES 100) or recipe2-sN-1000.json
set -e
n=$1; shift
for s in "$@"; do
  /usr/bin/time -f "seed $s: %e s" ../../../.venv/bin/cntrain eval pendulum --eval-seed 10000 \
    --checkpoint ../pendulum-energy/e100-s$s/policy.pt --episodes $n \
    --rollout --rollout-candidates 256 --rollout-sigma 1.5 > recipe2-s$s-$n.json
done
