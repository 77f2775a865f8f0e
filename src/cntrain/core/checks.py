"""Checks of a training step's inputs and critic scores, without a host sync per step.

Every batch is checked (float, the networks' dtype, finite) and so is every critic result
(:mod:`cntrain.core.critic`).  On CPU the checks run at once.  Reading a flag of a tensor on an
accelerator would stall its queue at every step, so there the non-finite inputs and scores are
counted on the device and checked with one host sync per evaluation (:meth:`StepChecks.flush`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from .critic import NonFinite, call_critic, call_critic_deferred, critic_name, nonfinite_error

__all__ = ["StepChecks"]


class StepChecks:
    """The input and score checks of one trainer (``dtype``: its networks' parameters')."""

    def __init__(self, critic: Callable[..., Any], nonfinite: NonFinite, dtype: torch.dtype) -> None:
        self.critic, self.nonfinite, self.dtype = critic, nonfinite, dtype
        self._bad_inputs: Tensor | None = None  # on the device: any non-finite input since the flush
        self._bad_scores: Tensor | None = None  # on the device: non-finite scores since the flush

    def dtype_of(self, x: Tensor, what: str) -> None:
        """``x`` must have the networks' dtype (a float64 sampler with float32 networks would
        fail deep inside the forward pass)."""
        if x.dtype != self.dtype:
            raise ValueError(
                f"{what} gives {x.dtype} inputs but the networks are {self.dtype}: return "
                f"{self.dtype} inputs (e.g. x.to({self.dtype})), or build the networks in "
                f"{x.dtype} (model=lambda: mlp(...).to({x.dtype}))"
            )

    def fit_args(self, inputs: Any, max_steps: Any, val_inputs: Any, eval_every: Any, patience: Any,
                 batch_size: int, on_eval: Any) -> None:
        """The arguments of :meth:`~cntrain.CollaborativeTrainer.fit`."""
        if not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        if not isinstance(eval_every, int) or eval_every < 1:
            raise ValueError(f"eval_every must be an integer >= 1, got {eval_every!r}")
        if patience is not None and patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {patience!r}")
        if not isinstance(val_inputs, Tensor) or val_inputs.dim() < 2 or len(val_inputs) == 0:
            raise ValueError("val_inputs must be a non-empty tensor [M, in_features]")
        self.dtype_of(val_inputs, "val_inputs")
        if isinstance(inputs, Tensor):
            if len(inputs) < batch_size:
                raise ValueError(f"dataset has {len(inputs)} rows, fewer than batch_size={batch_size}")
            self.dtype_of(inputs, "the training dataset")
        if on_eval is not None and not callable(on_eval):
            raise ValueError("on_eval must be callable: on_eval(step, scores, networks) -> bool | None")

    def sampled(self, x: Any, sampler: Callable[..., Any], batch_size: int) -> None:
        """What ``sampler(batch_size, generator)`` returned must be a ``[B, in]`` batch."""
        name = str(getattr(sampler, "__name__", "") or critic_name(sampler))
        if not isinstance(x, Tensor) or x.dim() < 2 or x.shape[0] != batch_size:
            got = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(
                f"sampler must return a tensor [batch_size={batch_size}, in_features], got {got}"
            )
        if not x.is_floating_point():
            raise ValueError(f"sampler {name!r} returned non-float inputs ({x.dtype})")
        self.dtype_of(x, f"sampler {name!r}")
        bad = ~torch.isfinite(x).all()
        if x.device.type != "cpu":
            self._bad_inputs = bad if self._bad_inputs is None else self._bad_inputs | bad
        elif bool(bad):
            raise ValueError(f"sampler {name!r} returned non-finite inputs")

    def scores(self, x: Tensor, y: Tensor) -> tuple[Tensor, int]:
        """``(scores [N, B], non-finite count checked now)`` of the critic on ``y: [N, B, ...]``."""
        if y.device.type == "cpu":
            return call_critic(self.critic, x, y, self.nonfinite)
        scores, n_bad = call_critic_deferred(self.critic, x, y)
        self._bad_scores = n_bad if self._bad_scores is None else self._bad_scores + n_bad
        return scores, 0

    def flush(self) -> int:
        """Check what was counted on the device since the last flush (one host sync); returns
        the number of non-finite scores (an error under ``nonfinite="raise"``)."""
        bad_inputs, bad_scores = self._bad_inputs, self._bad_scores
        self._bad_inputs = self._bad_scores = None
        if bad_inputs is not None and bool(bad_inputs):
            raise ValueError("the sampler returned non-finite inputs (since the last evaluation)")
        n_bad = 0 if bad_scores is None else int(bad_scores)
        if n_bad and self.nonfinite == "raise":
            raise nonfinite_error(self.critic, n_bad, "the scores since the last evaluation")
        return n_bad
