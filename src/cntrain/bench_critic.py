"""``cntrain bench critic``: a simulator-like critic in process and on 1, 2 and 4 Ray actors.

The critic (:class:`SleepCritic`) scores each (network, input) row with a closed formula and
sleeps to stand for a simulator: ``kind="rows"`` sleeps ``us_per_row`` per scored row (the
default 100 us: 3 x 256 rows = 77 ms a call), so splitting rows over actors divides the cost;
``kind="latency"`` sleeps a fixed ``latency_ms`` per call whatever its rows (a remote service's
round trip), so splitting gains nothing.  Sleeping, the critic scales past the machine's cores.

Per configuration (``in_process`` and ``actors_K``): milliseconds per critic call and rows scored
per second (median of rounds interleaved between the configurations, so a machine that gets
busier affects them alike), ``speedup`` over in process, ``overhead_ms`` = the call's time minus
the ideal one (``kind="rows"``: the in-process time divided by K, a perfect split;
``"latency"``: the in-process time, as splitting cannot help), ``bytes_per_call`` (numpy
payload sent and received, from :class:`~cntrain.parallel.RayCritic`'s counters),
``driver_cpu_ms_per_call`` (CPU time of this process, Ray's threads included: the driver's
serial share, which grows with the actors), ``identical`` (scores equal to in process bit for
bit) and ``cnt_steps_per_s`` (a real
:meth:`~cntrain.CollaborativeTrainer.train_step` loop on a small task with that critic).
``transports`` (RayCritic's): ``actors_K`` rows over sockets (the default transport; the
``speedup_K`` keys are theirs), ``ray_calls_K`` rows over Ray actor calls.  ``naive=True`` adds
``naive_K``: the split a first attempt would write (x repeated per row, one
``ray.get`` over ``np.array_split`` chunks, actors made once), on the same machine and rounds.

``extra``: further benchmarks (e.g. the MuJoCo critic's physics steps per second), each a
function ``fn(actors: tuple[int, ...]) -> dict`` whose result is reported under
``result["extra"][fn.__name__]``; :data:`EXTRA_BENCHES` holds the ones ``cntrain bench critic``
runs.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from .bench import time_ms
from .core.trainer import CollaborativeTrainer
from .nets import mlp

__all__ = ["SleepCritic", "bench_critic", "main", "mujoco_physics", "EXTRA_BENCHES", "ExtraBench"]

N, B, IN, OUT = 3, 256, 3, 25  # networks, batch, input and output widths of the small task
ExtraBench = Callable[[tuple[int, ...]], dict[str, Any]]
"""``fn(actors) -> dict``: a further row of ``cntrain bench critic`` (under ``extra``), measured on
in process and on each number of Ray actors listed."""


def mujoco_physics(actors: tuple[int, ...]) -> dict[str, Any]:
    """The MuJoCo critic's physics steps per second in process, 1 and 2 threads, against gymnasium
    stepping ``Reacher-v5`` (:func:`cntrain.tasks.mujoco.bench_physics`; ``actors`` unused)."""
    from .tasks.mujoco import bench_physics

    return dict(bench_physics())


EXTRA_BENCHES: list[ExtraBench] = [mujoco_physics]
"""The further benchmarks ``cntrain bench critic`` runs where their extra is installed (``mujoco``)."""
_PREFIX = {"socket": "actors", "ray": "ray_calls"}  # row names per transport: actors_K, ray_calls_K


class SleepCritic:
    """``critic(x: [B, in], y: [N, B, out]) -> [N, B]``: ``-|y - sin(x).sum()|^2`` per row, after
    sleeping ``us_per_row`` per row plus ``latency_ms`` per call."""

    def __init__(self, us_per_row: float = 100.0, latency_ms: float = 0.0) -> None:
        self.us_per_row, self.latency_ms = us_per_row, latency_ms

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        time.sleep(self.us_per_row * 1e-6 * y.shape[0] * y.shape[1] + self.latency_ms * 1e-3)
        return -((y - torch.sin(x).sum(-1, keepdim=True)) ** 2).sum(-1)


class _NaiveScorer:
    """The first-attempt actor: scores ``x_rows: [R, in]``, ``y_rows: [R, out]`` -> ``[R]``."""

    def __init__(self, critic: SleepCritic) -> None:
        self.critic = critic

    def score(self, x_rows: np.ndarray, y_rows: np.ndarray) -> np.ndarray:
        out = self.critic(torch.from_numpy(np.array(x_rows)), torch.from_numpy(np.array(y_rows))[None])
        return np.asarray(out.numpy()[0])


def _naive(ray: Any, critic: SleepCritic, k: int, actors: list[Any]) -> Callable[[Tensor, Tensor], Tensor]:
    """The naive split on ``k`` new actors (appended to ``actors``, for the caller to end)."""
    mine = [ray.remote(_NaiveScorer).remote(critic) for _ in range(k)]
    actors += mine
    ray.get([a.score.remote(np.zeros((1, IN), np.float32), np.zeros((1, OUT), np.float32)) for a in mine])

    def call(x: Tensor, y: Tensor) -> Tensor:
        n, b = y.shape[:2]
        xs = x.numpy()[np.arange(n * b) % b]  # x repeated per row
        parts = zip(np.array_split(xs, k), np.array_split(y.reshape(n * b, -1).numpy(), k), strict=True)
        out = ray.get([a.score.remote(xc, yc) for a, (xc, yc) in zip(mine, parts, strict=True)])
        return torch.from_numpy(np.concatenate(out)).view(n, b)

    return call


def _driver_cpu_ms(critic: Callable[[Tensor, Tensor], Tensor], x: Tensor, y: Tensor, calls: int = 5) -> float:
    """CPU milliseconds this process (all its threads, Ray's included) spends per call."""
    t0 = time.process_time()
    for _ in range(calls):
        critic(x, y)
    return (time.process_time() - t0) / calls * 1e3


def _trainer(critic: Callable[[Tensor, Tensor], Tensor]) -> CollaborativeTrainer:
    return CollaborativeTrainer(lambda: mlp(IN, (32, 32), OUT), critic, n_networks=N, batch_size=B, seed=0,
                                quiet=True)


def bench_critic(
    kind: Literal["rows", "latency"] = "rows", us_per_row: float = 100.0, latency_ms: float = 76.8,
    actors: Sequence[int] = (1, 2, 4), repeats: int = 5, naive: bool = False,
    extra: Sequence[ExtraBench] = (), address: str | None = None,
    transports: Sequence[Literal["socket", "ray"]] = ("socket", "ray"),
) -> dict[str, Any]:
    """One JSON-able dict (see the module docstring); ``repeats`` rounds of 3 calls per configuration."""
    if kind not in ("rows", "latency"):
        raise ValueError(f"--kind must be 'rows' or 'latency', got {kind!r}")
    if not actors or min(actors) < 1 or repeats < 1:
        raise ValueError("--actors must list integers >= 1 and --repeats be >= 1")
    actors = tuple(sorted(set(actors)))  # one critic per count (a repeated count would leak one)
    if (us_per_row if kind == "rows" else latency_ms) < 0:
        raise ValueError("--us-per-row and --latency-ms must be >= 0")
    import functools

    from ._extras import require_extra
    from .parallel import RayCritic

    ray = require_extra("ray", "ray", "cntrain bench critic")
    settings = {"us_per_row": us_per_row} if kind == "rows" else {"us_per_row": 0.0, "latency_ms": latency_ms}
    factory = functools.partial(SleepCritic, **settings)
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(B, IN, generator=g), torch.randn(N, B, OUT, generator=g)
    load = os.getloadavg()
    critics: dict[str, Callable[[Tensor, Tensor], Tensor]] = {"in_process": factory()}
    remote: dict[str, RayCritic] = {}
    naive_actors: list[Any] = []
    try:
        for t in transports:
            for k in actors:
                remote[f"{_PREFIX[t]}_{k}"] = RayCritic(factory, actors=k, address=address, transport=t)
        critics.update(remote)
        if naive:
            critics.update({f"naive_{k}": _naive(ray, factory(), k, naive_actors) for k in actors})
        expected = critics["in_process"](x, y)
        identical = {name: bool(torch.equal(c(x, y), expected)) for name, c in critics.items()}
        sent = {k: (c.stats.bytes_sent + c.stats.bytes_received, c.stats.calls) for k, c in remote.items()}
        ms = time_ms({name: functools.partial(c, x, y) for name, c in critics.items()}, repeats, 1, calls=3)
        calls = {k: c.stats.calls - sent[k][1] for k, c in remote.items()}
        bytes_per_call = {k: (c.stats.bytes_sent + c.stats.bytes_received - sent[k][0]) / max(1, calls[k])
                          for k, c in remote.items()}
        cpu_ms = {k: _driver_cpu_ms(c, x, y) for k, c in remote.items()}
        trainers = {name: _trainer(c) for name, c in critics.items()}
        batch = torch.randn(B, IN, generator=g)
        step_ms = time_ms({name: functools.partial(t.train_step, batch) for name, t in trainers.items()},
                          max(1, repeats // 2), 1, calls=2)
        out: dict[str, Any] = {"kind": kind, **settings, "rows_per_call": N * B}
        for name in critics:
            k = int(name.rsplit("_", 1)[1]) if name != "in_process" else 1
            row: dict[str, Any] = {"ms_per_call": ms[name], "rows_per_s": N * B / ms[name] * 1e3,
                                   "speedup": ms["in_process"] / ms[name],
                                   "cnt_steps_per_s": 1e3 / step_ms[name], "identical": identical[name]}
            if name != "in_process":  # what Ray adds to the ideal: a perfect split, or no gain at all
                row["overhead_ms"] = ms[name] - ms["in_process"] / (k if kind == "rows" else 1)
            if name in remote:
                row["transport"] = remote[name].transport
                row["bytes_per_call"] = bytes_per_call[name]
                row["driver_cpu_ms_per_call"] = cpu_ms[name]
            out[name] = row
        main_rows = _PREFIX[transports[0]]
        for k in actors:
            out[f"speedup_{k}"] = out[f"{main_rows}_{k}"]["speedup"]
        out["identical"] = all(identical.values())
        out["extra"] = {fn.__name__: fn(tuple(actors)) for fn in extra}
        out["load_average_1min"] = [round(load[0], 2), round(os.getloadavg()[0], 2)]  # before, after
        out["cpu_count"] = os.cpu_count()
        return out
    finally:
        for a in naive_actors:
            ray.kill(a)
        for c in remote.values():
            c.close()


def main(args: Sequence[str]) -> int:
    """``cntrain bench critic [--kind rows|latency] ...``: print :func:`bench_critic`'s JSON."""
    import argparse
    import json

    p = argparse.ArgumentParser(prog="cntrain bench critic",
                                description="critic throughput in process and on Ray actors")
    p.add_argument("--kind", choices=["rows", "latency"], default="rows",
                   help="rows: cost per scored row (splits well); latency: a fixed cost per call (does not)")
    p.add_argument("--us-per-row", type=float, default=100.0, help="kind rows: sleep per scored row")
    p.add_argument("--latency-ms", type=float, default=76.8, help="kind latency: sleep per call")
    p.add_argument("--actors", type=int, nargs="+", default=[1, 2, 4], help="Ray actor counts to measure")
    p.add_argument("--repeats", type=int, default=5, help="interleaved rounds of 3 calls per configuration")
    p.add_argument("--naive", action="store_true",
                   help="also time the naive split (x per row, one ray.get over np.array_split chunks)")
    p.add_argument("--address", default=None, help="Ray cluster to join (default: start Ray here)")
    p.add_argument("--transport", choices=["socket", "ray", "both"], default="both",
                   help="RayCritic's transport(s) to time: actors_K rows (socket), ray_calls_K rows (ray)")
    p.add_argument("--no-mujoco", action="store_true",
                   help="skip the MuJoCo critic's physics steps/s (run where cntrain[mujoco] is installed)")
    ns = p.parse_args(list(args))
    import importlib.util

    extra = [] if ns.no_mujoco or importlib.util.find_spec("mujoco") is None else EXTRA_BENCHES
    transports: tuple[Literal["socket", "ray"], ...] = (("socket", "ray") if ns.transport == "both"
                                                        else (ns.transport,))
    print(json.dumps(bench_critic(ns.kind, ns.us_per_row, ns.latency_ms, tuple(ns.actors), ns.repeats,
                                  naive=ns.naive, extra=extra, address=ns.address, transports=transports),
                     indent=2))
    return 0
