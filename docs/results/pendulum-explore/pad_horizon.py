"""Widen a pendulum run's kept networks from H to H2 planned torques, for `--init-from`.

    python docs/results/pendulum-explore/pad_horizon.py SRC/policy.pt OUT.pt 50

The output layer gets H2 rows: the first H are the trained ones, the new ones are zero (so
the new torques start at 2 tanh(0) = 0 N m); the hidden layers are unchanged. The networks'
first H torques are checked to be unchanged. OUT.pt holds only the stacked networks, which is
all `CollaborativeTrainer.init_from` reads.
"""

import sys

import torch

from cntrain.core import checkpoint
from cntrain.core.ensemble import StackedEnsemble

src, dst, h2 = sys.argv[1], sys.argv[2], int(sys.argv[3])
ck = checkpoint.read_checkpoint(src)
nets = []
for net in ck["networks"]:  # Linear, ReLU, x3, Linear(30, H), Tanh, Affine
    old = net[6]
    new = torch.nn.Linear(old.in_features, h2)
    with torch.no_grad():
        new.weight.zero_()
        new.bias.zero_()
        new.weight[: old.out_features] = old.weight
        new.bias[: old.out_features] = old.bias
    layers = list(net)
    layers[6] = new
    nets.append(torch.nn.Sequential(*layers))
members = iter(nets)
ens = StackedEnsemble(lambda: next(members), len(nets))
with torch.no_grad():
    x = torch.randn(64, 3, generator=torch.Generator().manual_seed(0))
    h = ck["networks"][0][6].out_features
    diff = max(float((ens(x)[i, :, :h] - n(x)).abs().max()) for i, n in enumerate(ck["networks"]))
assert diff < 1e-5, diff
torch.save({"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "ensemble": ens.state_dict()}, dst)
print(f"{dst}: {len(nets)} networks, {h} -> {h2} torques (first {h} unchanged to {diff:.1e})")
