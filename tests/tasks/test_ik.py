from pathlib import Path

import pytest
import torch

from cntrain import CollaborativeTrainer
from cntrain.core.ensemble import StackedEnsemble
from cntrain.tasks import ik
from cntrain.tasks.kinematics import sawyer

CHAIN = sawyer()


def test_bounded_outputs_stay_within_the_joint_limits() -> None:
    torch.manual_seed(0)
    net = ik.make_network(CHAIN, (16, 16))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(50)  # saturate the tanh
        q = net(torch.randn(2000, 3))
    lo, hi = CHAIN.lower.float(), CHAIN.upper.float()
    assert bool((q >= lo).all() and (q <= hi).all())
    assert float(q[:, 1].min()) < -3.7 and float(q[:, 1].max()) > 2.2  # the whole range is reachable


def test_bounded_network_takes_the_fused_path_and_ranks_bounded_outputs() -> None:
    ens = StackedEnsemble(lambda: ik.make_network(CHAIN, (8,)), 3)
    assert ens.backend == "fused"
    y = ens(torch.zeros(4, 3))
    assert bool((y <= CHAIN.upper.float()).all())


def test_critics_score_exact_solutions_zero() -> None:
    q = CHAIN.sample(32, torch.Generator().manual_seed(0))
    x = CHAIN.fk(q)
    scores = ik.ik_critic(CHAIN)(x, torch.stack([q, q + 0.1]))
    assert scores.shape == (2, 32) and float(scores[0].abs().max()) < 1e-5 and float(scores[1].max()) < 0
    fk_scores = ik.fk_critic(CHAIN)(q, torch.stack([x, x + 0.03]))
    torch.testing.assert_close(fk_scores[1], torch.full((32,), -0.03 * 3 ** 0.5), atol=1e-6, rtol=0)


def test_pair_sampler_restricts_one_joint() -> None:
    x, q = ik.pair_sampler(CHAIN, (0, 1.0, 1.5))(500, torch.Generator().manual_seed(0))
    assert x.shape == (500, 3) and q.shape == (500, 7)
    assert float(q[:, 0].min()) >= 1.0 and float(q[:, 0].max()) <= 1.5
    torch.testing.assert_close(CHAIN.fk(q), x)


def test_summarize_cm() -> None:
    row = ik.summarize_cm(torch.tensor([0.0005, 0.005, 0.05, 0.5]), torch.tensor([0.01, 0.01, 0.01, 0.01]))
    assert row["mean"] == pytest.approx(13.8875) and row["within_1cm"] == 0.5 and row["within_1mm"] == 0.25
    assert row["mean_vs_jacobian"] == pytest.approx(1.0)


def test_cnt_learns_sawyer_ik_from_the_critic_alone() -> None:
    """Tiny learning test (fixed seed): 1500 steps of [64]*2 CNT get under 12 cm (9.3 cm measured)
    and under a quarter of the untrained error (115 cm)."""
    sample = ik.target_sampler(CHAIN)
    x_val = sample(500, torch.Generator().manual_seed(1))
    trainer = CollaborativeTrainer(lambda: ik.make_network(CHAIN, (64, 64)), ik.ik_critic(CHAIN),
                                   batch_size=128, seed=0, lr=3e-3, lr_schedule="cosine", lr_final=1e-4,
                                   quiet=True)
    _, err0 = ik.reach_errors(trainer.ensemble.network(0), CHAIN, x_val)
    result = trainer.fit(sample, max_steps=1500, val_inputs=x_val, eval_every=500, patience=None)
    _, err = ik.reach_errors(result.network, CHAIN, x_val)
    assert float(err.mean()) < 0.12 and float(err.mean()) < float(err0.mean()) / 4, (err.mean(), err0.mean())


def test_best_by_critic_reaches_as_close_as_the_closest_network(tmp_path: Path) -> None:
    """Per target, BestByCritic with the IK critic lands exactly where the closest of its
    networks does; the critic pickles, so the module saves and loads as a checkpoint."""
    from cntrain.core.checkpoint import load, save_network
    from cntrain.core.ensemble import BestByCritic

    torch.manual_seed(0)
    nets = [ik.make_network(CHAIN, (16,)) for _ in range(3)]
    x = ik.target_sampler(CHAIN)(400, torch.Generator().manual_seed(3))
    errs = torch.stack([ik.reach_errors(n, CHAIN, x)[1] for n in nets])  # [3, 400]
    best = BestByCritic(nets, ik.ik_critic(CHAIN))
    _, err = ik.reach_errors(best, CHAIN, x)
    torch.testing.assert_close(err, errs.min(0).values)
    assert len(set(errs.argmin(0).tolist())) == 3  # every network is the closest somewhere
    save_network(tmp_path / "b.pt", best)
    torch.testing.assert_close(load(tmp_path / "b.pt")(x), best(x))


class Const(torch.nn.Module):
    def __init__(self, out: torch.Tensor) -> None:
        super().__init__()
        self.out = out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out.expand(x.shape[0], -1)


def test_ik_task_evaluates_against_the_targets_and_the_reference() -> None:
    q = CHAIN.neutral.float().unsqueeze(0)
    t = ik.ik_task(CHAIN, (8,), n_test=50, test_seed=4, first=10)
    assert t.name == "ik" and t.paper["theta1@200"] == {"mean": 4.20, "std": 0.71} and t.evaluate is not None
    x = t.inputs(50, 4)
    torch.testing.assert_close(x, ik.target_sampler(CHAIN)(50, torch.Generator().manual_seed(4)))
    row = t.evaluate(Const(q))
    to_target = (CHAIN.fk(q) - x).norm(dim=-1)
    assert row["mean"] == pytest.approx(100 * float(to_target.double().mean()))
    assert row["first10"]["mean"] == pytest.approx(100 * float(to_target[:10].double().mean()))
    assert "mean_vs_jacobian" not in row
    ref = ik.ik_task(CHAIN, (8,), n_test=50, test_seed=4, reference_q=q.expand(50, -1), first=10)
    assert ref.evaluate is not None and ref.evaluate(Const(q))["mean_vs_jacobian"] == 0.0
    assert t.make_network()(x).shape == (50, 7)
    torch.testing.assert_close(t.critic(x, torch.stack([q.expand(50, -1)])), -to_target.unsqueeze(0))


def test_fk_task_scores_the_exact_model_zero() -> None:
    class Exact(torch.nn.Module):
        def forward(self, q: torch.Tensor) -> torch.Tensor:
            return CHAIN.fk(q)

    t = ik.fk_task(CHAIN, (8,), n_test=40, test_seed=2)
    assert t.name == "fk" and t.paper["phi"] == {"mean": 3.57, "std": 0.41} and t.evaluate is not None
    assert t.evaluate(Exact()) == {"mean": 0.0, "std": 0.0, "median": 0.0, "max": 0.0}
    q = t.inputs(40, 2)
    offset = Const(torch.zeros(1, 3))
    assert t.evaluate(offset)["max"] == pytest.approx(100 * float(CHAIN.fk(q).norm(dim=-1).max()))
    assert t.make_network()(q).shape == (40, 3)
