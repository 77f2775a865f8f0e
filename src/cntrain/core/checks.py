"""Checks of a training step's inputs and critic scores, without a host sync per step.

Every batch is checked (float, the networks' dtype, finite) and so is every critic result
(:mod:`cntrain.core.critic`).  On CPU the checks run at once.  Reading a flag of a tensor on an
accelerator would stall its queue at every step, so there the non-finite inputs and scores are
counted on the device and checked with one host sync per evaluation (:meth:`StepChecks.flush`).
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from .critic import NonFinite, call_critic, call_critic_deferred, critic_name, nonfinite_error

__all__ = ["StepChecks", "trainer_args", "writable_checkpoint"]


def trainer_args(*, critic: Any, n_networks: Any, lr: Any, batch_size: Any, lr_schedule: Any, lr_final: Any,
                 warmup_steps: Any, schedule_steps: Any, nonfinite: Any, selection: Any, distance: Any,
                 explore_sigma: Any, explore_samples: Any, seed: Any, collapse_fraction: Any, device: Any
                 ) -> torch.device:
    """Checks of the :class:`~cntrain.CollaborativeTrainer` arguments, before it builds anything
    (``ValueError`` naming the argument); returns the device."""
    if not isinstance(n_networks, int) or n_networks < 2:
        raise ValueError(f"n_networks must be an integer >= 2 (paper: 3), got {n_networks!r}")
    if not (lr > 0 and math.isfinite(lr)):
        raise ValueError(f"lr must be a positive number, got {lr!r}")
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    if not callable(lr_schedule) and lr_schedule not in ("constant", "cosine"):
        raise ValueError(f"lr_schedule must be 'constant', 'cosine' or a function of the step, "
                         f"got {lr_schedule!r}")
    if not 0 <= lr_final <= lr:
        raise ValueError(f"lr_final must be in [0, lr={lr}], got {lr_final!r}")
    if warmup_steps < 0:
        raise ValueError(f"warmup_steps must be >= 0, got {warmup_steps!r}")
    if schedule_steps is not None and schedule_steps < 1:
        raise ValueError(f"schedule_steps must be >= 1 or None, got {schedule_steps!r}")
    if nonfinite not in ("raise", "worst"):
        raise ValueError(f"nonfinite must be 'raise' or 'worst', got {nonfinite!r}")
    if selection not in ("random", "best", "ensemble"):
        raise ValueError(f"selection must be random|best|ensemble, got {selection!r}")
    if distance not in ("l1", "l2"):
        raise ValueError(f"distance must be 'l1' (paper, Eq. 1) or 'l2', got {distance!r}")
    if not callable(critic):
        raise ValueError("critic must be callable: critic(x [B, in], y [N, B, out]) -> [N, B]")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) < 2**63:
        raise ValueError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    if not (isinstance(collapse_fraction, (int, float)) and 0 < collapse_fraction <= 1):
        raise ValueError(f"collapse_fraction must be a number in (0, 1] (default 0.5), "
                         f"got {collapse_fraction!r}")
    if not (explore_sigma >= 0 and math.isfinite(explore_sigma)):
        raise ValueError(f"explore_sigma must be a number >= 0 (0: off), got {explore_sigma!r}")
    if not isinstance(explore_samples, int) or explore_samples < 1:
        raise ValueError(f"explore_samples must be an integer >= 1, got {explore_samples!r}")
    if explore_samples > 1 and not explore_sigma:
        raise ValueError("explore_samples > 1 needs explore_sigma > 0 (the draws would all be equal)")
    try:
        dev = torch.device(device)
        torch.empty(1, device=dev)  # e.g. "cuda" without CUDA fails here, not at the first step
    except (RuntimeError, AssertionError, TypeError, ValueError) as exc:
        raise ValueError(f"device {str(device)!r} is not available here ({exc}); pass device='cpu' or an "
                         f"available accelerator (torch.cuda.is_available())") from None
    return dev


def writable_checkpoint(path: str | Path) -> None:
    """``fit``'s ``checkpoint_path`` can be written: its folder is made (as the first save would)
    and a probe file written and removed there, before the first step."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"checkpoint_path {str(p)!r} is a folder; pass a file path "
                         f"(e.g. {str(p / 'ck.pt')!r})")
    probe = p.parent / f".{p.name}.probe-{os.getpid()}"
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"checkpoint_path {str(p)!r} cannot be written ({exc.strerror or exc}); "
                         "choose a writable folder") from None


class StepChecks:
    """The input and score checks of one trainer (``dtype``: its networks' parameters')."""

    def __init__(self, critic: Callable[..., Any], nonfinite: NonFinite, dtype: torch.dtype) -> None:
        self.critic, self.nonfinite, self.dtype = critic, nonfinite, dtype
        self._bad_inputs: Tensor | None = None  # on the device: any non-finite input since the flush
        self._bad_scores: Tensor | None = None  # on the device: non-finite scores since the flush
        self._bad_val = 0  # non-finite validation scores since the flush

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

    def first_batch(self, x: Tensor, inputs: Any, val_inputs: Tensor, ensemble: nn.Module) -> None:
        """Before the first step, on its batch ``x`` (already drawn, so the run's random stream is
        unchanged): ``val_inputs`` is finite and shaped like ``x``, and the networks accept ``x``."""
        what = "the training dataset" if isinstance(inputs, Tensor) else "the sampler"
        if tuple(val_inputs.shape[1:]) != tuple(x.shape[1:]):
            row = ", ".join(map(str, x.shape[1:]))
            raise ValueError(f"val_inputs rows have shape {tuple(val_inputs.shape[1:])} but {what} gives "
                             f"rows of shape {tuple(x.shape[1:])}; pass val_inputs [M, {row}]")
        if not bool(torch.isfinite(val_inputs).all()):
            raise ValueError(f"val_inputs holds {int((~torch.isfinite(val_inputs)).sum())} non-finite "
                             "value(s) (NaN or inf); pass finite validation inputs")
        mode = ensemble.training
        try:
            with torch.no_grad(), torch.random.fork_rng(devices=[]):
                ensemble.eval()
                ensemble(x)
        except RuntimeError as exc:
            raise ValueError(f"the networks do not accept {what}'s rows of shape {tuple(x.shape[1:])} "
                             f"({exc}); give inputs of the networks' input size, or build the networks "
                             "for these inputs") from None
        finally:
            ensemble.train(mode)

    def val_means(self, chunks: list[Tensor], total: int) -> list[float]:
        """Mean score per network from validation chunks' scores ``[N, b]`` (``nonfinite="worst"``:
        each NaN/inf one, already ``-inf``, counts as the worst finite score of this evaluation,
        so no mean becomes -inf; they are counted at the next :meth:`flush`)."""
        n_bad = sum(int((~torch.isfinite(c)).sum()) for c in chunks)
        if n_bad:
            finite = [c[torch.isfinite(c)] for c in chunks]
            lows = [float(f.min()) for f in finite if f.numel()]
            worst = min(lows) if lows else -float(torch.finfo(torch.float32).max)
            chunks = [c.masked_fill(~torch.isfinite(c), worst) for c in chunks]
            self._bad_val += n_bad
        sums = torch.zeros(len(chunks[0]), dtype=torch.float64)
        for c in chunks:
            sums += c.sum(dim=1).cpu()
        return (sums / total).tolist()

    def sampled(self, x: Any, sampler: Callable[..., Any], batch_size: int) -> None:
        """What ``sampler(batch_size, generator)`` returned must be a ``[B, in]`` batch."""

        def name() -> str:  # only built for a message, not on every step
            return str(getattr(sampler, "__name__", "") or critic_name(sampler))

        if not isinstance(x, Tensor) or x.dim() < 2 or x.shape[0] != batch_size:
            got = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(
                f"sampler must return a tensor [batch_size={batch_size}, in_features], got {got}"
            )
        if not x.is_floating_point():
            raise ValueError(f"sampler {name()!r} returned non-float inputs ({x.dtype})")
        if x.dtype != self.dtype:
            self.dtype_of(x, f"sampler {name()!r}")
        bad = ~torch.isfinite(x).all()
        if x.device.type != "cpu":
            self._bad_inputs = bad if self._bad_inputs is None else self._bad_inputs | bad
        elif bool(bad):
            raise ValueError(f"sampler {name()!r} returned non-finite inputs")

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
        bad_inputs, bad_scores, bad_val = self._bad_inputs, self._bad_scores, self._bad_val
        self._bad_inputs = self._bad_scores = None
        self._bad_val = 0
        if bad_inputs is not None and bool(bad_inputs):
            raise ValueError("the sampler returned non-finite inputs (since the last evaluation)")
        n_bad = 0 if bad_scores is None else int(bad_scores)
        if n_bad and self.nonfinite == "raise":
            raise nonfinite_error(self.critic, n_bad, "the scores since the last evaluation")
        return n_bad + bad_val
