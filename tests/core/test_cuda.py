"""The trainer on a CUDA device (skipped without one): the fused path keeps every tensor on the
device, and the input and score checks, counted on the device, still stop a bad run.

``CNTRAIN_TEST_DEVICE=cpu`` runs the same tests on the CPU (a check of the tests themselves)."""

import os

import pytest
import torch

import cntrain
from cntrain.core.critic import CriticError

from .test_trainer import critic, sampler

DEVICE = os.environ.get("CNTRAIN_TEST_DEVICE", "cuda")
pytestmark = pytest.mark.skipif(DEVICE == "cuda" and not torch.cuda.is_available(), reason="needs CUDA")

X_VAL = torch.linspace(-1, 1, 257).unsqueeze(1)


def make(**kw: object) -> cntrain.CollaborativeTrainer:
    args: dict = dict(model=lambda: cntrain.mlp(1, [32, 32], 1), critic=critic, lr=3e-3, batch_size=64,
                      seed=0, quiet=True, device=DEVICE)
    args.update(kw)
    return cntrain.CollaborativeTrainer(**args)


@pytest.mark.parametrize("width", [32, 1024])  # 1024: rows compacted in the backward (not SMALL_WORK)
def test_fused_path_on_cuda_matches_the_loop_path(width: int) -> None:
    torch.manual_seed(0)
    factory = lambda: cntrain.mlp(1, [width, width], 1)  # noqa: E731
    fused = cntrain.StackedEnsemble(factory, 3, "fused").to(DEVICE)
    loop = cntrain.StackedEnsemble(factory, 3, "loop").to(DEVICE)
    loop.load_state_dict(fused.state_dict())
    x0 = torch.rand(256, 1, device=DEVICE) * 2 - 1
    rows = torch.arange(256, device=DEVICE)
    # no gradient for network i's rows b with b % 3 == i (as the CNT loss gives the best network)
    live = (rows % 3 != torch.arange(3, device=DEVICE).unsqueeze(1)).unsqueeze(-1)  # [3, 256, 1]
    grads = []
    for ens in (fused, loop):
        x = x0.clone().requires_grad_()
        (ens(x) * live).sum().backward()
        grads.append((x.grad, [p.grad for p in ens.parameters()]))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=1e-4, atol=1e-5)
    for a, b in zip(grads[0][1], grads[1][1], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_fit_on_cuda_learns_and_returns_cuda_networks() -> None:
    r = make().fit(sampler, max_steps=600, val_inputs=X_VAL, eval_every=200, patience=None)
    net = r.network
    assert next(net.parameters()).device.type == torch.device(DEVICE).type
    with torch.no_grad():
        x = X_VAL.to(DEVICE)
        assert float((net(x) - torch.sin(3 * x)).abs().mean()) < 0.2


def test_checks_counted_on_the_device_still_stop_the_run() -> None:
    def holes(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        s = critic(x, y)
        s[0, :2] = float("nan")
        return s

    with pytest.raises(CriticError, match="non-finite"):
        make(critic=holes).fit(sampler, max_steps=20, val_inputs=X_VAL, eval_every=10)
    r = make(critic=holes, nonfinite="worst").fit(sampler, max_steps=20, val_inputs=X_VAL[:4], eval_every=10)
    assert r.nonfinite_scores >= 40

    def cuda_holes(b: int, g: torch.Generator) -> torch.Tensor:
        x = sampler(b, g).to(DEVICE)
        x[0] = float("inf")
        return x

    with pytest.raises(ValueError, match="non-finite inputs"):
        make().fit(cuda_holes, max_steps=20, val_inputs=X_VAL, eval_every=10)
    with pytest.raises(ValueError, match="gives torch.float64 inputs"):
        make().fit(lambda b, g: sampler(b, g).double(), max_steps=20, val_inputs=X_VAL)
