"""``cntrain bench step``: milliseconds per training step, supervised vs CNT.

One step = forward, loss, backward, Adam update, at batch 256, depth 3, 1 input,
1 output (the Griewank shape).  CNT is timed three ways: the stacked/fused trio
(the trainer's default), a loop of 3 networks (``backend="loop"``), and the
critic alone (its cost is inside the CNT step times and reported apart).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch

from .core.critic import call_critic
from .core.trainer import CollaborativeTrainer
from .nets import mlp
from .tasks import griewank as task

__all__ = ["bench_step", "time_ms"]


def time_ms(fn: Callable[[], Any], repeats: int, warmup: int) -> float:
    """Median wall milliseconds of ``fn()`` over ``repeats`` rounds of 20 calls."""
    for _ in range(warmup):
        fn()
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(20):
            fn()
        rounds.append((time.perf_counter() - t0) / 20 * 1e3)
    return statistics.median(rounds)


def _row(width: int, x: torch.Tensor, repeats: int, warmup: int, seed: int) -> dict[str, Any]:
    def factory() -> torch.nn.Module:
        return mlp(1, [width] * 3, 1)

    torch.manual_seed(seed)
    net = factory()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    y_true = task.griewank(x)

    def supervised() -> None:
        loss = torch.nn.functional.l1_loss(net(x), y_true)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    batch = x.shape[0]
    stacked = CollaborativeTrainer(factory, task.critic, batch_size=batch, seed=seed, quiet=True)
    loop = CollaborativeTrainer(factory, task.critic, batch_size=batch, seed=seed, backend="loop", quiet=True)
    y3 = stacked.ensemble(x).detach()
    sup = time_ms(supervised, repeats, warmup)
    cnt_stacked = time_ms(lambda: stacked._step(x, 10**9), repeats, warmup)
    cnt_loop = time_ms(lambda: loop._step(x, 10**9), repeats, warmup)
    return {
        "width": width, "supervised_ms": sup, "cnt_stacked_ms": cnt_stacked, "cnt_loop_ms": cnt_loop,
        "critic_ms": time_ms(lambda: call_critic(task.critic, x, y3), repeats, warmup),
        "ratio_stacked": cnt_stacked / sup, "ratio_loop": cnt_loop / sup,
        "backend_stacked": stacked.ensemble.backend,
    }


def bench_step(widths: Sequence[int] = (200, 1000), batch_size: int = 256, repeats: int = 7,
               warmup: int = 20, seed: int = 0) -> dict[str, Any]:
    """Per-step milliseconds for each hidden width (3 layers), with ratios to supervised."""
    x = task.sample(batch_size, torch.Generator().manual_seed(seed))
    rows = [_row(w, x, repeats, warmup, seed) for w in widths]
    return {"rows": rows, "batch_size": batch_size, "depth": 3, "threads": torch.get_num_threads(),
            "torch": torch.__version__}
