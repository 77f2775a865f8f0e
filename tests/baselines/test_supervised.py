import pytest
import torch

import cntrain
from cntrain.baselines.supervised import train_supervised


def label(x: torch.Tensor) -> torch.Tensor:
    return torch.sin(3 * x)


def critic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return -(y - label(x)).abs().sum(-1)


def sampler(b: int, g: torch.Generator) -> torch.Tensor:
    return torch.rand(b, 1, generator=g) * 2 - 1


X_VAL = torch.linspace(-1, 1, 200).unsqueeze(1)


@pytest.mark.parametrize("loss", ["l1", "mse"])
def test_learns_and_keeps_best(loss: str) -> None:
    r = train_supervised(lambda: cntrain.mlp(1, [32, 32], 1), sampler, label, critic, loss=loss,  # type: ignore[arg-type]
                         lr=3e-3, batch_size=64, max_steps=1500, val_inputs=X_VAL, eval_every=250, quiet=True)
    with torch.no_grad():
        mae = float((r.network(X_VAL) - label(X_VAL)).abs().mean())
    assert mae < 0.05
    assert -mae == pytest.approx(r.best_val, rel=1e-5)
    assert r.samples_seen == 1500 * 64 and len(r.history.step) == 6


def test_same_init_and_batches_as_cnt_first_network() -> None:
    def factory() -> torch.nn.Module:
        return cntrain.mlp(1, [16], 1)

    def spy(store: list[torch.Tensor]):
        def sample(b: int, g: torch.Generator) -> torch.Tensor:
            store.append(sampler(b, g))
            return store[-1]
        return sample

    phi_seen: list[torch.Tensor] = []
    cnt_seen: list[torch.Tensor] = []
    r = train_supervised(factory, spy(phi_seen), label, critic, lr=1e-12, batch_size=8, max_steps=3,
                         val_inputs=X_VAL, eval_every=3, quiet=True, seed=7)
    t = cntrain.CollaborativeTrainer(factory, critic, batch_size=8, seed=7, quiet=True)
    theta1_init = t.ensemble.network(0)
    t.fit(spy(cnt_seen), max_steps=3, val_inputs=X_VAL, eval_every=3)
    assert len(phi_seen) == 3 and all(torch.equal(a, b) for a, b in zip(phi_seen, cnt_seen, strict=True))
    torch.testing.assert_close(r.network(X_VAL), theta1_init(X_VAL), atol=1e-8, rtol=0)


def test_bad_loss() -> None:
    with pytest.raises(ValueError, match="loss"):
        train_supervised(lambda: cntrain.mlp(1, [4], 1), sampler, label, critic, loss="huber",  # type: ignore[arg-type]
                         max_steps=1, val_inputs=X_VAL)


def test_pairs_and_objective_modes() -> None:
    def pairs(b: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        x = sampler(b, g)
        return x, label(x)

    kw = dict(lr=3e-3, batch_size=64, max_steps=600, val_inputs=X_VAL, eval_every=300, quiet=True)
    by_pairs = train_supervised(lambda: cntrain.mlp(1, [32, 32], 1), pairs, None, critic, **kw)  # type: ignore[arg-type]
    by_objective = train_supervised(lambda: cntrain.mlp(1, [32, 32], 1), sampler, None, critic,  # type: ignore[arg-type]
                                    objective=lambda x, y: (y - label(x)).abs().mean(), **kw)
    by_label = train_supervised(lambda: cntrain.mlp(1, [32, 32], 1), sampler, label, critic, **kw)  # type: ignore[arg-type]
    assert -by_label.best_val < 0.15  # the three are the same L1 regression on the same batches
    assert by_pairs.best_val == pytest.approx(by_label.best_val, rel=1e-5)
    assert by_objective.best_val == pytest.approx(by_label.best_val, rel=1e-5)
    with pytest.raises(ValueError, match="pairs"):
        train_supervised(lambda: cntrain.mlp(1, [4], 1), sampler, None, critic, max_steps=1, val_inputs=X_VAL)
