import io

import pytest
import torch
from torch import nn

from cntrain.baselines.ik import ClosestReach, joint_ranges, train_oracle, train_partitioned
from cntrain.tasks import ik
from cntrain.tasks.kinematics import sawyer

CHAIN = sawyer()


class Const(nn.Module):
    def __init__(self, q: torch.Tensor) -> None:
        super().__init__()
        self.q = q

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.q.expand(x.shape[0], -1)


def test_joint_ranges_cover_the_limits() -> None:
    r = joint_ranges(CHAIN, 0, 6)
    assert len(r) == 6 and r[0][0] == pytest.approx(-3.0503) and r[-1][1] == pytest.approx(3.0503)
    assert all(a[1] == pytest.approx(b[0]) for a, b in zip(r, r[1:], strict=False))
    with pytest.raises(ValueError, match="ensemble joint"):
        joint_ranges(CHAIN, 7, 6)


def test_closest_reach_picks_the_member_nearest_the_target_and_pickles() -> None:
    qa, qb = torch.zeros(1, 7), CHAIN.neutral.float().unsqueeze(0)
    ens = ClosestReach([Const(qa), Const(qb)], CHAIN)
    x = torch.cat([CHAIN.fk(qb), CHAIN.fk(qa)])  # target 0 is b's, target 1 is a's
    torch.testing.assert_close(ens(x), torch.cat([qb, qa]))
    buf = io.BytesIO()
    torch.save(ens, buf)
    buf.seek(0)
    again = torch.load(buf, weights_only=False)
    assert again.critic._chain is None  # rebuilt lazily from the stored URDF text
    torch.testing.assert_close(again(x), ens(x))


def test_ensemble_members_and_oracle_train() -> None:
    sample = ik.target_sampler(CHAIN)
    x_val = sample(200, torch.Generator().manual_seed(1))
    critic = ik.ik_critic(CHAIN)

    def model() -> nn.Module:
        return ik.make_network(CHAIN, (32,))

    kw = dict(max_steps=200, val_inputs=x_val, eval_every=100, patience=None, quiet=True, batch_size=64,
              lr=3e-3)
    ens, members = train_partitioned(model, CHAIN, critic, joint=0, parts=2, **kw)
    assert len(members) == 2 and ens(x_val).shape == (200, 7)
    oracle = train_oracle(model, CHAIN, sample, critic, **kw)
    torch.manual_seed(0)  # train_supervised's initialisation for seed 0
    _, err0 = ik.reach_errors(model(), CHAIN, x_val)
    _, err = ik.reach_errors(oracle.network, CHAIN, x_val)
    assert float(err.mean()) == pytest.approx(-oracle.best_val, rel=1e-4)
    assert float(err.mean()) < 0.5 * float(err0.mean())
