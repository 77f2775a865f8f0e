"""Supervised baseline phi (paper Section 4.1): one network regressed on labels.

Also the IK baselines' trainer: ``label=None`` takes ``(x, y)`` pairs from the sampler
(phi and the ensemble members of Table 3, labels = the joint angles that made x), and
``objective`` replaces the label loss by a differentiable task loss (the gradient oracle).

Same architecture, same optimiser, same learning-rate rule and the same samples
as CNT: with the same seed, phi starts from the same initialisation as CNT's
first network and draws exactly the same batches.  Validation uses the task's
critic on the same held-out inputs, and the same plateau rule stops it.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from ..core.critic import call_critic
from ..core.trainer import History, Sampler, Schedule, lr_at

__all__ = ["SupervisedResult", "train_supervised"]

Loss = Literal["l1", "mse"]
PairSampler = Callable[[int, torch.Generator], tuple[Tensor, Tensor]]


@dataclass
class SupervisedResult:
    network: nn.Module  # at its best validation score
    history: History  # val_score / train_loss rows hold one value
    best_val: float
    stop_reason: str
    steps: int
    samples_seen: int
    wall_s: float


def train_supervised(
    model: Callable[[], nn.Module], inputs: Sampler | PairSampler, label: Callable[[Tensor], Tensor] | None,
    critic: Callable[[Tensor, Tensor], Tensor], *, max_steps: int, val_inputs: Tensor,
    loss: Loss = "l1", lr: float = 1e-3, batch_size: int = 256, seed: int = 0,
    lr_schedule: Schedule = "constant", lr_final: float = 0.0, warmup_steps: int = 0,
    schedule_steps: int | None = None, eval_every: int = 250, patience: int | None = 10,
    max_time_s: float | None = None, quiet: bool = False, log_dir: str | Path | None = None,
    objective: Callable[[Tensor, Tensor], Tensor] | None = None, desc: str = "phi",
) -> SupervisedResult:
    """Train one ``model()`` on ``(x, label(x))``; ``label: [B, in] -> [B, out]``, or
    ``None``: ``inputs`` returns pairs ``(x, y)``.  ``objective(x, net(x)) -> scalar`` (to
    minimise), when given, is the loss instead of the label loss.
    ``log_dir``: TensorBoard folder for ``train/loss`` and ``eval/score``."""
    if loss not in ("l1", "mse"):
        raise ValueError(f"loss must be 'l1' or 'mse', got {loss!r}")
    if max_steps < 1 or eval_every < 1 or batch_size < 1 or not lr > 0:
        raise ValueError("max_steps, eval_every, batch_size must be >= 1 and lr > 0")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = model()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    loss_fn = nn.functional.l1_loss if loss == "l1" else nn.functional.mse_loss
    gen = torch.Generator().manual_seed(seed)
    history, best_val, best_state = History(), -math.inf, {k: v.clone() for k, v in net.state_dict().items()}
    bad, loss_sum, n_loss, stop = 0, 0.0, 0, "max_steps"
    writer = None
    if log_dir is not None:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(log_dir))
    t0 = time.perf_counter()
    bar = tqdm(total=max_steps, disable=quiet or not sys.stderr.isatty(), desc=desc, unit="step")
    step = 0
    try:
        while step < max_steps:
            lr_now = lr_at(step, schedule_steps or max_steps, lr, lr_schedule, lr_final, warmup_steps)
            for group in opt.param_groups:
                group["lr"] = lr_now
            drawn = inputs(batch_size, gen)
            if isinstance(drawn, tuple):
                x, y_true = drawn
            else:
                x = drawn
                if objective is None:
                    if label is None:
                        raise ValueError("label=None needs a sampler returning (x, y) pairs")
                    with torch.no_grad():
                        y_true = label(x)
            batch_loss = objective(x, net(x)) if objective is not None else loss_fn(net(x), y_true)
            opt.zero_grad(set_to_none=True)
            batch_loss.backward()
            opt.step()
            loss_sum, n_loss, step = loss_sum + batch_loss.item(), n_loss + 1, step + 1
            bar.update(1)
            timed_out = max_time_s is not None and time.perf_counter() - t0 >= max_time_s
            if step % eval_every == 0 or step == max_steps or timed_out:
                with torch.no_grad():
                    y_val = net(val_inputs).unsqueeze(0)  # [1, M, out]
                    score = float(call_critic(critic, val_inputs, y_val)[0].double().mean())
                bad = 0 if score > best_val else bad + 1  # the plateau rule, on one network
                if score > best_val:
                    best_val, best_state = score, {k: v.clone() for k, v in net.state_dict().items()}
                history.append(step, step * batch_size, [loss_sum / n_loss], [score], lr_now,
                               time.perf_counter() - t0)
                if writer is not None:
                    writer.add_scalar("train/loss", loss_sum / n_loss, step)
                    writer.add_scalar("eval/score", score, step)
                loss_sum, n_loss = 0.0, 0
                if patience is not None and bad >= patience:
                    stop = "patience"
                    break
            if timed_out:
                stop = "max_time"
                break
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    net.load_state_dict(best_state)
    return SupervisedResult(network=net.eval(), history=history, best_val=best_val, stop_reason=stop,
                            steps=step, samples_seen=step * batch_size, wall_s=time.perf_counter() - t0)
