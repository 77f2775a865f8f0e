import pytest
import torch
from torch import nn

from cntrain.core import fused_mlp
from cntrain.core.ensemble import BestByCritic, EnsembleAverage, StackedEnsemble, is_fusable_mlp
from cntrain.core.ranking import cnt_losses
from cntrain.nets import Affine, mlp


class Residual(nn.Module):
    """A module the fused path cannot take (forces vmap/loop)."""

    def __init__(self) -> None:
        super().__init__()
        self.a = nn.Linear(2, 8)
        self.b = nn.Linear(8, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.b(torch.tanh(self.a(x)))


def build(factory, backend: str, seed: int = 0) -> StackedEnsemble:
    torch.manual_seed(seed)
    return StackedEnsemble(factory, 3, backend)  # type: ignore[arg-type]


def outputs_and_grads(ens: StackedEnsemble, x: torch.Tensor) -> tuple[torch.Tensor, dict]:
    y = ens(x)
    scores = -(y ** 2).sum(-1)
    cnt_losses(y, scores).sum().backward()
    return y.detach(), {k: p.grad.clone() for k, p in ens.params().items()}


FACTORIES = [
    lambda: mlp(2, [16, 16], 2),
    lambda: nn.Sequential(Affine(0.5), nn.Linear(2, 4), nn.Tanh(), nn.Linear(4, 2)),
    lambda: nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 2), nn.Tanh(),
                          Affine([2.0, 0.5], [0.1, -1.0])),  # per-feature scale (joint limits)
]


@pytest.mark.parametrize("factory", FACTORIES)
def test_fused_vmap_loop_agree(factory) -> None:
    x = torch.randn(7, 2)
    results = {b: outputs_and_grads(build(factory, b), x) for b in ("fused", "vmap", "loop")}
    y0, g0 = results["loop"]
    for b in ("fused", "vmap"):
        y, g = results[b]
        torch.testing.assert_close(y, y0)
        for k in g0:
            torch.testing.assert_close(g[k], g0[k])


def test_vmap_loop_agree_on_custom_module() -> None:
    x = torch.randn(5, 2)
    assert build(Residual, "auto").backend == "vmap"
    (y1, g1), (y2, g2) = (outputs_and_grads(build(Residual, b), x) for b in ("vmap", "loop"))
    torch.testing.assert_close(y1, y2)
    for k in g1:
        torch.testing.assert_close(g1[k], g2[k])


def test_matches_independent_modules_and_inits_differ() -> None:
    torch.manual_seed(3)
    nets = [mlp(1, [8], 1) for _ in range(3)]
    ens = build(lambda: mlp(1, [8], 1), "fused", seed=3)
    x = torch.randn(4, 1)
    y = ens(x)
    for i, net in enumerate(nets):
        torch.testing.assert_close(y[i], net(x))
        torch.testing.assert_close(ens.network(i)(x), net(x))
    assert not torch.equal(y[0], y[1])


def test_gradient_isolation_per_network_parameters() -> None:
    ens = build(lambda: mlp(2, [8], 1), "fused")
    y = ens(torch.randn(6, 2))
    losses = cnt_losses(y, torch.randn(3, 6))
    params = list(ens.params().values())
    for n in range(3):
        grads = torch.autograd.grad(losses[n], params, retain_graph=True)
        others = [m for m in range(3) if m != n]
        for g in grads:
            assert torch.all(g[others] == 0)
        assert any(bool(g[n].abs().sum() > 0) for g in grads)


def test_fusable_detection() -> None:
    assert is_fusable_mlp(mlp(1, [4], 1))
    assert not is_fusable_mlp(Residual())
    assert not is_fusable_mlp(nn.Sequential(nn.Linear(1, 2, bias=False)))
    assert not is_fusable_mlp(nn.Sequential(nn.Linear(1, 2), nn.BatchNorm1d(2)))
    with pytest.raises(ValueError, match="fused"):
        StackedEnsemble(Residual, 2, "fused")


def test_factory_errors() -> None:
    with pytest.raises(ValueError, match="nn.Module"):
        StackedEnsemble(lambda: 3, 2)  # type: ignore[arg-type, return-value]
    sizes = iter([4, 5])
    with pytest.raises(ValueError, match="identical"):
        StackedEnsemble(lambda: mlp(1, [next(sizes)], 1), 2)


def test_ensemble_average() -> None:
    ens = build(lambda: mlp(1, [4], 2), "fused")
    avg = EnsembleAverage(ens.networks())
    x = torch.randn(3, 1)
    torch.testing.assert_close(avg(x), ens(x).mean(0))


class Constant(nn.Module):
    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.full((x.shape[0], 1), self.value)


def closest_to_x(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """scores [N, B] = -|y - x| for scalar inputs and outputs."""
    return -(y[..., 0] - x[:, 0]).abs()


def test_best_by_critic_keeps_each_inputs_best_member() -> None:
    best = BestByCritic([Constant(0.0), Constant(1.0), Constant(5.0)], closest_to_x)
    x = torch.tensor([[-3.0], [0.4], [0.6], [2.9], [3.1], [9.0]])
    assert best(x)[:, 0].tolist() == [0.0, 0.0, 1.0, 1.0, 5.0, 5.0]


def test_best_by_critic_ranks_nonfinite_scores_last() -> None:
    def nan_for_the_first(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        scores = closest_to_x(x, y)
        scores[0] = float("nan")
        return scores

    best = BestByCritic([Constant(0.0), Constant(1.0)], nan_for_the_first)
    assert best(torch.zeros(3, 1))[:, 0].tolist() == [1.0, 1.0, 1.0]


def test_best_by_critic_checks_the_score_shape() -> None:
    best = BestByCritic([Constant(0.0), Constant(1.0)], lambda x, y: y.sum(0))
    with pytest.raises(ValueError, match=r"\[N, B\] = \[2, 4\]"):
        best(torch.zeros(4, 1))


ACTIVATIONS = [nn.ReLU(), nn.Tanh(), nn.Sigmoid(), nn.LeakyReLU(0.1), nn.Hardtanh(-0.5, 0.5)]


@pytest.mark.parametrize("act", ACTIVATIONS)
@pytest.mark.parametrize("d_in", [1, 3])
@pytest.mark.parametrize("small_work", [0, 1 << 40], ids=["per-network-mm-live-rows", "bmm-all-rows"])
def test_fused_backward_matches_autograd_with_zero_rows_and_input_grad(
    act: nn.Module, d_in: int, small_work: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fused_mlp, "SMALL_WORK", small_work)  # both paths of the fused stack
    def factory() -> nn.Module:  # the activation module is shared, as users often write it
        return nn.Sequential(Affine(2.0, 0.1), nn.Linear(d_in, 6), act, nn.Linear(6, 6), act,
                             nn.Linear(6, 2))

    fused, loop = build(factory, "fused"), build(factory, "loop")
    x1 = torch.randn(9, d_in, requires_grad=True)
    x2 = x1.detach().clone().requires_grad_()
    weights = torch.randn(3, 9, 2)
    weights[0, :4] = 0  # rows with zero output gradient, unevenly spread over networks
    weights[2, 5:] = 0
    (fused(x1) * weights).sum().backward()
    (loop(x2) * weights).sum().backward()
    for (k, p), q in zip(fused.params().items(), loop.params().values(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, msg=k)
    torch.testing.assert_close(x1.grad, x2.grad)
