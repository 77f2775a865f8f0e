"""Beyond the paper, a scratch variant of Eq. 1 (not a package option): the Eq. 2-3 targets are built
on the torques the critic scored (clipped to [-2, 2]) as usual, then clamped to |u| <= 2 U and the
absolute difference is taken in pre-tanh space, |atanh(y / 2) - atanh(target / 2)|, so a network
whose `2 tanh` output is saturated at the wrong bound gets a full-size pull back instead of one
scaled by tanh' ~ 0. It replaces `cntrain.core.trainer.cnt_losses` in this process and runs the CLI:

    python hspace.py U cntrain-arguments...
    OMP_NUM_THREADS=1 python docs/results/pendulum-terminal-dp/hspace.py 0.995 reproduce pendulum --budget quick \
        --recipe recommended --methods cnt --episodes 100 --quiet --seed 0 --out hspace-rec-s0
    (the same plus --horizon 5 --terminal-value dp --terminal-weight 1 --terminal-steps-to-go 195 -> hspace-h5-s0)
"""
import sys
import torch
import cntrain.core.trainer as T
from cntrain.core.ranking import cnt_targets

U = float(sys.argv[1])
B = 2.0

def patched(y, scores, distance="l1", scored=None):
    src = (y if scored is None else scored).clamp(-B, B)
    targets, active = cnt_targets(src, scores)
    h = torch.atanh((y / B).clamp(-1 + 1e-6, 1 - 1e-6))
    ht = torch.atanh((targets / B).clamp(-U, U))
    per = (h - ht).abs().mean(-1)
    return (per * active).mean(1)

T.cnt_losses = patched
from cntrain.cli import main
sys.exit(main(sys.argv[2:]))
