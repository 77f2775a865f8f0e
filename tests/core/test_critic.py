import numpy as np
import pytest
import torch

from cntrain.core.critic import CriticError, call_critic, check_scores, numpy_critic


def good(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return -(y - x).abs().sum(-1)


def test_accepts_good_scores() -> None:
    s, bad = call_critic(good, torch.zeros(4, 1), torch.ones(3, 4, 1))
    assert s.shape == (3, 4) and bad == 0


def test_wrong_shape_names_critic_and_shape() -> None:
    def flat(x, y):
        return y.sum()

    with pytest.raises(CriticError, match=r"flat.*shape \(\).*\[3, 4\]"):
        call_critic(flat, torch.zeros(4, 1), torch.ones(3, 4, 1))


def test_not_a_tensor() -> None:
    with pytest.raises(CriticError, match="numpy_critic"):
        check_scores([1, 2], 3, 4, good)


def test_nan_counts_and_fix() -> None:
    s = torch.zeros(3, 4)
    s[0, 1] = float("nan")
    s[2, 3] = float("inf")
    with pytest.raises(CriticError, match=r"2 non-finite.*nonfinite='worst'"):
        check_scores(s, 3, 4, good)
    out, n = check_scores(s, 3, 4, good, nonfinite="worst")
    assert n == 2 and out[0, 1] == -float("inf") and out[2, 3] == -float("inf")


def test_raising_critic_is_named() -> None:
    def broken(x, y):
        raise KeyError("boom")

    with pytest.raises(CriticError, match=r"broken.*KeyError"):
        call_critic(broken, torch.zeros(2, 1), torch.zeros(3, 2, 1))


def test_bool_dtype_rejected() -> None:
    with pytest.raises(CriticError, match="dtype"):
        check_scores(torch.zeros(3, 4, dtype=torch.bool), 3, 4, good)


def test_called_without_grad() -> None:
    seen = {}

    def spy(x, y):
        seen["grad"] = torch.is_grad_enabled()
        seen["requires_grad"] = y.requires_grad
        return y.sum(-1)

    call_critic(spy, torch.zeros(2, 1), torch.zeros(3, 2, 1, requires_grad=True))
    assert seen == {"grad": False, "requires_grad": False}


def test_numpy_adapter() -> None:
    def np_critic(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        assert isinstance(x, np.ndarray) and isinstance(y, np.ndarray)
        return -np.abs(y - x).sum(-1)

    c = numpy_critic(np_critic)
    s, _ = call_critic(c, torch.zeros(4, 1), torch.ones(3, 4, 1))
    assert s.dtype == torch.float32 and torch.all(s == -1)
    with pytest.raises(CriticError, match=r"lambda.*\(5,\)"):
        call_critic(numpy_critic(lambda x, y: np.zeros(5)), torch.zeros(4, 1), torch.ones(3, 4, 1))
