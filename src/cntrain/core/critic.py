"""The critic protocol: ``critic(x: [B, *in], y: [N, B, *out]) -> scores: [N, B]``.

Higher scores are better.  The trainer calls the critic under ``torch.no_grad()`` on copies of ``x`` and ``y``
(CNT never differentiates through it: it may be a simulator, a reward, a
measurement) and validates every result with :func:`check_scores`.

A critic written with numpy is wrapped by :func:`numpy_critic`: it receives
numpy arrays and may return an array or a list.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, Protocol

import numpy as np
import torch
from torch import Tensor

__all__ = ["Critic", "NonFinite", "CriticError", "check_scores", "call_critic", "call_critic_deferred",
           "numpy_critic", "critic_name", "nonfinite_error"]

NonFinite = Literal["raise", "worst"]


class Critic(Protocol):
    """``critic(x: [B, *in], y: [N, B, *out]) -> scores: [N, B]``, higher is better."""

    def __call__(self, x: Tensor, y: Tensor) -> Tensor: ...


class CriticError(ValueError):
    """The critic raised or returned something that cannot be ranked."""


def critic_name(critic: Callable[..., Any]) -> str:
    """A readable name of a critic (or any callable) for error messages."""
    name = getattr(critic, "__qualname__", None) or getattr(critic, "__name__", None)
    return str(name) if name else type(critic).__name__


def _checked(scores: Any, n_networks: int, batch: int, critic: Callable[..., Any]) -> Tensor:
    """Type, shape and dtype of one critic result (no host sync) -> detached float scores."""
    name = critic_name(critic)
    if not isinstance(scores, Tensor):
        raise CriticError(
            f"critic {name!r} returned {type(scores).__name__}, expected a torch.Tensor "
            f"of shape [N, B] = [{n_networks}, {batch}]; wrap a numpy critic with "
            "cntrain.numpy_critic"
        )
    if tuple(scores.shape) != (n_networks, batch):
        raise CriticError(
            f"critic {name!r} returned scores of shape {tuple(scores.shape)}, expected "
            f"[N, B] = [{n_networks}, {batch}] (one score per network and input; reduce "
            "over output dimensions inside the critic)"
        )
    if not scores.is_floating_point():  # the README: a non-float dtype stops training
        raise CriticError(
            f"critic {name!r} returned dtype {scores.dtype}; return float scores "
            "(e.g. scores.float()): integer scores tie too often to rank"
        )
    return scores.detach()


def nonfinite_error(critic: Callable[..., Any], n_bad: int, total: int | str) -> CriticError:
    """The error for ``n_bad`` NaN/inf scores out of ``total`` under ``nonfinite="raise"``."""
    return CriticError(
        f"critic {critic_name(critic)!r} returned {n_bad} non-finite score(s) (NaN or inf) out of "
        f"{total}; fix the critic, or pass nonfinite='worst' to rank such outputs last"
    )


def check_scores(
    scores: Any, n_networks: int, batch: int, critic: Callable[..., Any],
    nonfinite: NonFinite = "raise",
) -> tuple[Tensor, int]:
    """Validate one critic result; returns ``(scores: [N, B] float, n_nonfinite)``.

    With ``nonfinite="worst"`` NaN/inf entries become ``-inf`` (ranked last,
    ties among them to the lower network index); with ``"raise"`` they are an error.
    """
    scores = _checked(scores, n_networks, batch, critic)
    bad = ~torch.isfinite(scores)
    n_bad = int(bad.sum())
    if n_bad:
        if nonfinite == "raise":
            raise nonfinite_error(critic, n_bad, scores.numel())
        scores = scores.masked_fill(bad, float("-inf"))
    return scores, n_bad


def _call(critic: Callable[..., Any], x: Tensor, y: Tensor) -> Any:
    """The critic on copies of ``x`` and ``y``: a critic that writes into its arguments in place
    cannot change the batch or the outputs that the ranking losses then use."""
    with torch.no_grad():
        try:
            return critic(x.detach().clone(), y.detach().clone())
        except CriticError:
            raise
        except Exception as exc:  # the critic is user code: name it in the message
            raise CriticError(
                f"critic {critic_name(critic)!r} raised {type(exc).__name__}: {exc}"
            ) from exc


def call_critic(
    critic: Callable[..., Any], x: Tensor, y: Tensor, nonfinite: NonFinite = "raise"
) -> tuple[Tensor, int]:
    """Run ``critic(x, y)`` under no_grad and validate: ``y: [N, B, ...] -> [N, B]``."""
    return check_scores(_call(critic, x, y), y.shape[0], y.shape[1], critic, nonfinite)


def call_critic_deferred(critic: Callable[..., Any], x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`call_critic` without a host sync (for scores on an accelerator): NaN/inf scores
    become ``-inf`` and their count comes back as a 0-d tensor on the scores' device, for the
    caller to check later (``nonfinite="raise"``: at the next evaluation)."""
    scores = _checked(_call(critic, x, y), y.shape[0], y.shape[1], critic)
    bad = ~torch.isfinite(scores)
    return scores.masked_fill(bad, float("-inf")), bad.sum()


def numpy_critic(fn: Callable[[np.ndarray, np.ndarray], Any]) -> Critic:
    """Adapt a numpy critic ``fn(x: ndarray [B, in], y: ndarray [N, B, out]) -> [N, B]``."""

    def wrapped(x: Tensor, y: Tensor) -> Tensor:
        out = fn(x.detach().cpu().numpy(), y.detach().cpu().numpy())
        return torch.as_tensor(np.asarray(out, dtype=np.float64), device=y.device).to(y.dtype)

    wrapped.__qualname__ = critic_name(fn)
    return wrapped
