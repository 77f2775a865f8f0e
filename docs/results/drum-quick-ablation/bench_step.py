"""Milliseconds per drum training step and its parts (wall and this thread's CPU time).

    OMP_NUM_THREADS=1 PYTHONPATH=src python docs/results/drum-quick-ablation/bench_step.py [--batch 256]

Uses only public APIs, so the same script times older commits (PYTHONPATH of a checkout).
CPU time (``time.thread_time``) is reported beside wall time because the development
machine is shared: wall time there depends on the other jobs, CPU time much less.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import torch

from cntrain.core.trainer import CollaborativeTrainer
from cntrain.tasks import drum as task
from cntrain.tasks import drum_material as material
from cntrain.tasks.drum_plant import DrumConfig, StickState, commands_to_ms, simulate


def timed(f: Callable[[], object], repeats: int) -> dict[str, float]:
    """Means over ``repeats`` calls after one warm-up call: ms wall, ms CPU."""
    f()
    w0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(repeats):
        f()
    wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
    return {"wall_ms": wall / repeats * 1e3, "cpu_ms": cpu / repeats * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--channels", type=int, nargs="+", default=[48, 48])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--precision", default=None, help="bfloat16 | float32 (newer commits only)")
    args = ap.parse_args()
    torch.manual_seed(0)
    cfg = DrumConfig()
    pool = material.training_windows(32, cfg, seed=1000)
    critic = task.make_critic(cfg, "dense")
    extra = {} if args.precision is None else {"precision": args.precision}

    def network() -> torch.nn.Module:
        return task.make_network(cfg, tuple(args.channels), "conv", **extra)

    trainer = CollaborativeTrainer(network, critic,
                                   n_networks=3, lr=3e-3, batch_size=args.batch, backend="loop",
                                   lr_schedule="cosine", lr_final=1.5e-4, schedule_steps=10_000, quiet=True)
    x = trainer._batch(pool)
    with torch.no_grad():
        y = trainer.ensemble(x)
    n, b, k = y.shape
    state = StickState(torch.zeros(n * b), torch.zeros(n * b), torch.zeros(n * b, 0))
    u = torch.cat([commands_to_ms(y.reshape(n * b, k), cfg), torch.zeros(n * b, 50)], -1)
    out = {
        "threads": torch.get_num_threads(), "batch": args.batch, "channels": args.channels,
        "precision": args.precision or "float32",
        "step": timed(lambda: trainer._step(trainer._batch(pool), 10_000), args.repeats),
        "forward": timed(lambda: trainer.ensemble(x), args.repeats),
        "critic": timed(lambda: critic(x, y), args.repeats),
        "simulate_3B_sticks_250ms": timed(lambda: simulate(state, u, cfg), args.repeats),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
