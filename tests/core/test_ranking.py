import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cntrain.core.ranking import cnt_losses, cnt_targets, rank_order, ranks

from .ranking_vectors import CASES


def loop_losses(y: torch.Tensor, scores: torch.Tensor) -> list[float]:
    """Eq. 1-3 sample by sample, written as plainly as possible."""
    n, b, _ = y.shape
    total = [0.0] * n
    for j in range(b):
        order = sorted(range(n), key=lambda i: (-float(scores[i, j]), i))
        for k, i in enumerate(order):
            if k == 0:
                continue
            if k == n - 1:
                target = 2 * y[order[0], j] - y[i, j]
            else:
                target = y[order[k - 1], j]
            total[i] += float((y[i, j] - target).abs().mean())
    return [t / b for t in total]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"N{c['n_networks']}")
def test_reference_vectors(case: dict) -> None:
    y = torch.tensor(case["y"], dtype=torch.float64)
    s = torch.tensor(case["scores"], dtype=torch.float64)
    assert cnt_losses(y, s).tolist() == pytest.approx(case["losses"], abs=1e-9)


def test_hand_computed_n2() -> None:
    # net 0 better on sample 0, net 1 better on sample 1.
    y = torch.tensor([[[1.0], [4.0]], [[3.0], [2.0]]])
    s = torch.tensor([[0.0, -1.0], [-1.0, 0.0]])
    # sample 0: net1 worst -> target 2*1-3 = -1, |3-(-1)| = 4; sample 1: net0 worst -> 2*2-4=0, |4-0|=4
    assert cnt_losses(y, s).tolist() == [2.0, 2.0]


def test_hand_computed_n3_middle_and_reflection() -> None:
    y = torch.tensor([[[0.0, 0.0]], [[1.0, 2.0]], [[3.0, 3.0]]])  # N=3, B=1, D=2
    s = torch.tensor([[0.5], [0.9], [0.1]])  # ranking: net1 > net0 > net2
    targets, active = cnt_targets(y, s)
    assert targets[0].tolist() == [[1.0, 2.0]]  # middle follows the best
    assert targets[2].tolist() == [[-1.0, 1.0]]  # 2*best - worst
    assert active[:, 0].tolist() == [True, False, True]
    assert cnt_losses(y, s).tolist() == pytest.approx([1.5, 0.0, 3.0])


def test_hand_computed_squared_distance() -> None:
    y = torch.tensor([[[0.0, 0.0]], [[1.0, 2.0]], [[3.0, 3.0]]])  # as above: net1 > net0 > net2
    s = torch.tensor([[0.5], [0.9], [0.1]])
    # net0 -> (1, 2): (1 + 4) / 2; net2 -> (-1, 1): (16 + 4) / 2; the best gets nothing
    assert cnt_losses(y, s, "l2").tolist() == pytest.approx([2.5, 0.0, 10.0])
    with pytest.raises(ValueError, match="distance"):
        cnt_losses(y, s, "huber")  # type: ignore[arg-type]


def test_targets_from_the_scored_outputs() -> None:
    y = torch.tensor([[[0.0, 0.0]], [[1.0, 2.0]], [[3.0, 3.0]]])  # the networks' own outputs
    scored = y + torch.tensor([[[0.5, 0.0]], [[0.0, -1.0]], [[1.0, 1.0]]])  # what the critic saw
    s = torch.tensor([[0.5], [0.9], [0.1]])  # net1 > net0 > net2
    # net0 -> scored best (1, 1): (1 + 1) / 2; net2 -> 2 * (1, 1) - (4, 4) = (-2, -2): (5 + 5) / 2
    assert cnt_losses(y, s, scored=scored).tolist() == pytest.approx([1.0, 0.0, 5.0])
    assert cnt_losses(y, s, scored=y).tolist() == cnt_losses(y, s).tolist()
    with pytest.raises(ValueError, match="scored must have the shape"):
        cnt_losses(y, s, scored=scored[:, :, :1])


def test_hand_computed_n4_chain() -> None:
    y = torch.tensor([[[4.0]], [[3.0]], [[2.0]], [[1.0]]])
    s = torch.tensor([[4.0], [3.0], [2.0], [1.0]])
    # rank 2 -> 4, rank 3 -> 3, worst -> 2*4-1 = 7
    assert cnt_losses(y, s).tolist() == pytest.approx([0.0, 1.0, 1.0, 6.0])


def test_ties_go_to_lower_index() -> None:
    s = torch.tensor([[1.0, 2.0], [1.0, 2.0], [1.0, 0.0]])
    assert rank_order(s)[:, 0].tolist() == [0, 1, 2]
    assert rank_order(s)[:, 1].tolist() == [0, 1, 2]
    y = torch.tensor([[[0.0], [0.0]], [[1.0], [1.0]], [[2.0], [2.0]]])
    # all tied on sample 0: net0 best, net1 -> 0 (|1|), net2 -> 2*0-2 = -2 (|4|)
    losses = cnt_losses(y[:, :1], s[:, :1])
    assert losses.tolist() == pytest.approx([0.0, 1.0, 4.0])


def test_neg_inf_ranks_last() -> None:
    s = torch.tensor([[-math.inf], [0.0], [-math.inf]])
    assert rank_order(s)[:, 0].tolist() == [1, 0, 2]


def test_targets_are_detached_and_gradient_only_from_own_output() -> None:
    y = torch.randn(3, 5, 2, requires_grad=True)
    s = torch.randn(3, 5)
    losses = cnt_losses(y, s)
    for n in range(3):
        (g,) = torch.autograd.grad(losses[n], y, retain_graph=True)
        others = [m for m in range(3) if m != n]
        assert torch.all(g[others] == 0)


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match="shape"):
        cnt_losses(torch.zeros(3, 4), torch.zeros(3, 4))
    with pytest.raises(ValueError, match=r"\[N, B\]"):
        cnt_losses(torch.zeros(3, 4, 1), torch.zeros(3, 5))
    with pytest.raises(ValueError, match="at least 2"):
        cnt_losses(torch.zeros(1, 4, 1), torch.zeros(1, 4))


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 5), b=st.integers(1, 6), d=st.integers(1, 3), seed=st.integers(0, 10_000),
    tie=st.booleans(),
)
def test_matches_loop(n: int, b: int, d: int, seed: int, tie: bool) -> None:
    g = torch.Generator().manual_seed(seed)
    y = torch.randn(n, b, d, generator=g, dtype=torch.float64)
    s = torch.randn(n, b, generator=g, dtype=torch.float64)
    if tie:
        s = s.round()  # plenty of ties
    assert cnt_losses(y, s).tolist() == pytest.approx(loop_losses(y, s), abs=1e-12)
    r = ranks(s)
    assert sorted(r[:, 0].tolist()) == list(range(n))
