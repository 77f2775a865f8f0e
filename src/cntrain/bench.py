"""``cntrain bench step``: milliseconds per training step, supervised vs CNT.

One step = forward, loss, backward, Adam update, at batch 256, depth 3, 1 input,
1 output (the Griewank shape).  CNT is timed three ways with the trainer's public
:meth:`~cntrain.CollaborativeTrainer.train_step` (the step ``fit`` runs): the stacked/fused
trio (the trainer's default), a loop of 3 networks (``backend="loop"``), and the critic alone
(its cost is inside the CNT step times and reported apart).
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

__all__ = ["bench_step", "bench_ik", "time_ms"]


def time_ms(
    fns: dict[str, Callable[[], Any]], repeats: int, warmup: int, calls: int = 20
) -> dict[str, float]:
    """Median wall milliseconds per call of each ``fn``, over ``repeats`` rounds of
    ``calls`` calls.  Rounds of the different functions are interleaved, so a
    machine that gets busier or quieter during the run affects all of them alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    rounds: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            rounds[name].append((time.perf_counter() - t0) / calls * 1e3)
    return {k: statistics.median(v) for k, v in rounds.items()}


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
    ms = time_ms({
        "supervised_ms": supervised,
        "cnt_stacked_ms": lambda: stacked.train_step(x),
        "cnt_loop_ms": lambda: loop.train_step(x),
        "critic_ms": lambda: call_critic(task.critic, x, y3),
    }, repeats, warmup)
    return {
        "width": width, **ms,
        "ratio_stacked": ms["cnt_stacked_ms"] / ms["supervised_ms"],
        "ratio_loop": ms["cnt_loop_ms"] / ms["supervised_ms"],
        "backend_stacked": stacked.ensemble.backend,
    }


def bench_step(widths: Sequence[int] = (200, 1000), batch_size: int = 256, repeats: int = 7,
               warmup: int = 20, seed: int = 0) -> dict[str, Any]:
    """Per-step milliseconds for each hidden width (3 layers), with ratios to supervised."""
    x = task.sample(batch_size, torch.Generator().manual_seed(seed))
    rows = [_row(w, x, repeats, warmup, seed) for w in widths]
    return {"rows": rows, "batch_size": batch_size, "depth": 3, "threads": torch.get_num_threads(),
            "torch": torch.__version__}


def bench_ik(checkpoint: str, n_targets: int = 10_000, repeats: int = 5, seed: int = 0,
             urdf: str | None = None, ee: str | None = None, jacobian_retries: int = 4,
             jacobian_iterations: int = 50, refine_iterations: Sequence[int] = (1, 2, 5, 10)
             ) -> dict[str, Any]:
    """``cntrain bench ik``: the trained IK network against Jacobian IK on the same
    ``n_targets`` reachable targets (one batch each), the network-seeded Jacobian refinement
    (``refined``: one row per K in ``refine_iterations`` and the default K, end to end: network,
    refinement and fallbacks), and FK critic evaluations per second at CNT's batch (3 networks x 256).
    Jacobian IK and the refined rows run in ``min(repeats, 3)`` interleaved rounds (so a machine
    that gets busier or quieter affects both alike); their times are the medians, of wall seconds
    (``solutions_per_s``) and of this process's CPU seconds (``cpu_solutions_per_s``: less sensitive
    to other jobs on a shared machine)."""
    from .baselines.jacobian_ik import REFINE_ITERATIONS, jacobian_ik
    from .solve import RefinedIK, load_ik
    from .tasks.ik import reach_errors, target_sampler

    net, chain = load_ik(checkpoint, urdf, ee)
    x = target_sampler(chain)(n_targets, torch.Generator().manual_seed(seed))
    q3 = chain.sample(3 * 256, torch.Generator().manual_seed(seed + 1)).reshape(3, 256, chain.dof)
    with torch.no_grad():
        ms = time_ms({"net": lambda: net(x), "fk": lambda: chain.fk(q3)}, repeats, warmup=2, calls=3)
    _, net_err = reach_errors(net, chain, x)
    solvers = {k: RefinedIK(net, chain, k, fallback_retries=jacobian_retries,
                            fallback_iterations=jacobian_iterations)
               for k in sorted({*refine_iterations, REFINE_ITERATIONS})}
    jac_walls: list[float] = []
    jac_cpu: list[float] = []
    walls: dict[int, list[float]] = {k: [] for k in solvers}
    cpu: dict[int, list[float]] = {k: [] for k in solvers}
    results: dict[int, Any] = {}
    for _ in range(max(1, min(repeats, 3))):
        c0 = time.process_time()
        jac = jacobian_ik(chain, x, jacobian_retries, jacobian_iterations, seed=seed, chunk=n_targets)
        jac_cpu.append(time.process_time() - c0)
        jac_walls.append(jac.wall_s)
        for k, ik in solvers.items():  # deterministic: the same answers every round
            c0 = time.process_time()
            results[k] = ik(x)
            cpu[k].append(time.process_time() - c0)
            walls[k].append(results[k].wall_s)
    net_rate, jac_rate = n_targets / (ms["net"] / 1e3), n_targets / statistics.median(jac_walls)
    jac_cpu_rate = n_targets / statistics.median(jac_cpu)
    refined = []
    for k, res in results.items():
        rate, cpu_rate = n_targets / statistics.median(walls[k]), n_targets / statistics.median(cpu[k])
        refined.append({"iterations": k, "solutions_per_s": rate,
                        "mean_error_cm": 100 * float(res.error.mean()),
                        "max_error_cm": 100 * float(res.error.max()),
                        "within_1mm": float((res.error < 1e-3).double().mean()),
                        "fallbacks": int(res.fell_back.sum()), "speedup_vs_jacobian": rate / jac_rate,
                        "cpu_solutions_per_s": cpu_rate, "cpu_speedup_vs_jacobian": cpu_rate / jac_cpu_rate,
                        "default": k == REFINE_ITERATIONS})
    return {"net_solutions_per_s": net_rate, "jacobian_solutions_per_s": jac_rate,
            "jacobian_cpu_solutions_per_s": jac_cpu_rate,
            "speedup": net_rate / jac_rate, "net_mean_error_cm": 100 * float(net_err.mean()),
            "net_max_error_cm": 100 * float(net_err.max()),
            "net_within_1mm": float((net_err < 1e-3).double().mean()),
            "jacobian_mean_error_cm": 100 * float(jac.error.mean()),
            "jacobian_max_error_cm": 100 * float(jac.error.max()),
            "jacobian_success_rate": jac.success_rate, "refined": refined,
            "fk_evals_per_s": 3 * 256 / (ms["fk"] / 1e3), "rounds": len(jac_walls),
            "n_targets": n_targets, "threads": torch.get_num_threads(), "checkpoint": str(checkpoint)}
