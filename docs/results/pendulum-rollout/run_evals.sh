#!/bin/bash
# usage: bash run_evals.sh PREFIX RUN_GLOB SEED...   e.g. bash run_evals.sh recipe ../pendulum-energy/e100-s 0 2 4
# writes PREFIX-sN-E.json (E = 100, 1000) with the rollout setting picked by pick_settings.py, and
# PREFIX-sN-1000-alone.json (the network alone, first 1,000 episodes)
set -e
prefix=$1; run=$2; shift 2
C="../../../.venv/bin/cntrain eval pendulum --eval-seed 10000"
for s in "$@"; do
  for e in 100 1000; do
    $C --checkpoint $run$s/policy.pt --episodes $e --rollout --rollout-candidates 64 --rollout-sigma 1.0 > $prefix-s$s-$e.json
  done
  $C --checkpoint $run$s/policy.pt --episodes 1000 > $prefix-s$s-1000-alone.json
  echo "$prefix seed $s done $(date +%T)"
done
