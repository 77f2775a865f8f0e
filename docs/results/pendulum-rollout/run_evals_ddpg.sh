#!/bin/bash
# usage: bash run_evals_ddpg.sh MODELS_DIR SEED...  (MODELS_DIR/ddpg-sN/checkpoints/ddpg.zip: the SB3 DDPG
# models of ../pendulum-energy/ddpg-sN, trained by the command in that folder's COMMANDS.md)
# writes ddpg-sN-100.json: the model inside the rollout algorithm (one-torque base controller)
set -e
dir=$1; shift
for s in "$@"; do
  ../../../.venv/bin/cntrain eval pendulum --eval-seed 10000 --checkpoint $dir/ddpg-s$s/checkpoints/ddpg.zip \
    --episodes 100 --rollout --rollout-candidates 64 --rollout-sigma 1.0 > ddpg-s$s-100.json
  echo "ddpg seed $s done $(date +%T)"
done
