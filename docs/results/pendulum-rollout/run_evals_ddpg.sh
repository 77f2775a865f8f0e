#!/bin/bash
# usage: bash run_evals_ddpg.sh MODELS_DIR K SIGMA SEED...  (MODELS_DIR/ddpg-sN/checkpoints/ddpg.zip: the SB3
# DDPG models of ../pendulum-energy/ddpg-sN, trained by the command in that folder's COMMANDS.md)
# writes ddpg-sN-100.json (K 64, sigma 1.0) or ddpg-k256-sN-100.json (K 256): the model inside the
# rollout algorithm (one-torque base controller), 100 episodes
set -e
dir=$1; k=$2; sigma=$3; shift 3
tag=ddpg; [ "$k" != 64 ] && tag=ddpg-k$k
for s in "$@"; do
  /usr/bin/time -f "ddpg seed $s K $k: %e s" ../../../.venv/bin/cntrain eval pendulum --eval-seed 10000 \
    --checkpoint $dir/ddpg-s$s/checkpoints/ddpg.zip --episodes 100 --rollout --rollout-candidates $k \
    --rollout-sigma $sigma > $tag-s$s-100.json
done
