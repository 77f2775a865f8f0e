"""A critic scored on Ray actors: ``RayCritic(factory, actors=4)`` (``pip install 'cntrain[ray]'``).

The trainer calls its critic once per step, ``critic(x: [B, in], y: [N, B, out]) -> [N, B]``.  A
:class:`RayCritic` is such a critic; it keeps ``actors`` Ray actors, each of which builds its own
critic once with ``factory()`` (a MuJoCo model, a client connection), and on every call splits the
``N * B`` (network, input) rows into equal contiguous chunks, one per actor, scores them in
parallel and puts the scores back in order::

    with RayCritic(functools.partial(MyCritic, model_path), actors=4) as critic:
        result = CollaborativeTrainer(make_net, critic).fit(sample, 10_000, x_val)

What an actor scores: rows ``r0..r1`` of the grid flattened as ``r = n * B + b``, with one call
``critic(x[b_rows]: [R, in], y_rows: [1, R, out]) -> [1, R]``.  The scores equal the in-process
critic's bit for bit when the critic scores every (network, input) row on its own (a simulator,
a reward, an element-wise formula); a critic whose score of one row depends on the other rows
(a rank within the batch, a batch norm) cannot be split.  The trainer already asks critics not
to assume N rows (``explore_samples``).

Copies: arrays travel as numpy data, never as pickled tensors: a small one (under 100 kB) as one
``bytes`` object, which Ray serialises several times faster than a small array, a large one
through Ray's object store, where the actor reads it without a copy.  Each chunk carries only
what it needs: its own rows of ``y`` and, when it is shorter than ``B``, just its rows of ``x``;
longer chunks share all of ``x`` (``ray.put`` once per call when large).  The actor copies its
chunk once (the critic may write into its arguments).  Each chunk is sent as soon as it is
packed, every actor's first chunk first, so the first actor scores while the next chunk is
packed and sent; ``chunks_per_actor > 1`` pipelines further (an actor scores one chunk while its
next arrives), which pays off only where transfers are slow next to Ray's per-task cost.

Faults: an actor that dies (a crash in the critic, ``ray.kill``, a lost node) or does not answer
within ``timeout_s`` is replaced by a new one built with ``factory()``, and its chunks are scored
again once; a second failure raises :class:`~cntrain.CriticError` naming the actor and the rows.
A critic that raises an exception is not retried (it is user code, deterministic): the error
names the actor and the exception.  No row is lost or reordered.

Ray is started on this machine on the first ``RayCritic`` unless it is already initialised
(``ray.init`` with no dashboard, quiet logging and worker processes at the driver's priority
instead of Ray's default niceness 15); ``address="ray://..."`` or ``"auto"`` joins a cluster.
:meth:`RayCritic.close` ends the actors, and Ray when a RayCritic started it and the last one closes.
"""

from __future__ import annotations

import inspect
import logging
import math
import os
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ._extras import require_extra
from .core.critic import CriticError, critic_name

__all__ = ["RayCritic", "CriticFactory"]

log = logging.getLogger("cntrain")

CriticFactory = Callable[[], Callable[[Tensor, Tensor], Tensor]]
"""A picklable zero-argument callable that builds a critic (called once in every actor)."""

_OPEN: set[int] = set()  # ids of the RayCritics not closed yet
_STARTED: list[bool] = []  # [True] while Ray runs because a RayCritic started it
PUT_BYTES = 100 * 1024  # x at least this large is ray.put once (Ray inlines smaller task arguments)


class _Scorer:
    """The Ray actor: one critic built by ``factory()``, scoring chunks of flattened rows."""

    def __init__(self, factory: CriticFactory) -> None:
        self.critic = factory()
        if not callable(self.critic):
            raise TypeError(f"the critic factory returned {type(self.critic).__name__}, not a critic")

    def where(self) -> str:
        """``pid P on HOST``, for error messages."""
        return f"pid {os.getpid()} on {socket.gethostname()}"

    def score(self, x_wire: Wire, offset: int, y_wire: Wire) -> Wire:
        """One chunk of R rows: ``y: [R, *out]``, their inputs ``x[(offset + r) % len(x)]`` for
        ``r < R`` (``x: [M, *in]``, all of it or just the chunk's rows) -> scores ``[R]`` from
        ``critic(x_rows: [R, *in], y: [1, R, *out])``."""
        x, y = _unwire(x_wire), _unwire(y_wire)
        rows = (offset + np.arange(len(y))) % len(x)
        xt = torch.from_numpy(x[rows])  # fancy indexing copies: writable, the critic's own
        yt = torch.from_numpy(np.array(y)).unsqueeze(0)  # [1, R, *out], a writable copy
        with torch.no_grad():
            s = self.critic(xt, yt)
        if not isinstance(s, Tensor) or tuple(s.shape) != (1, len(y)) or not s.is_floating_point():
            what = f"shape {tuple(s.shape)} {s.dtype}" if isinstance(s, Tensor) else type(s).__name__
            r = len(y)
            raise CriticError(f"critic {critic_name(self.critic)!r} returned {what} for a chunk called as "
                              f"critic(x [{r}, ...], y [1, {r}, ...]); expected float scores [1, {r}]")
        return _wire(np.ascontiguousarray(s.detach().cpu().numpy().reshape(-1)))


@dataclass
class _Chunk:
    start: int
    stop: int
    actor: int
    piece: int  # its rank within the actor's share
    generation: int = 0  # the actor generation it was sent to
    retried: bool = False
    ref: Any = None
    args: tuple[Any, int, Any] = (None, 0, None)  # what score() gets (kept for a retry)
    nbytes: int = 0  # of args, as sent


@dataclass
class _Stats:
    """Counters over the critic's life (the bench reads them)."""

    calls: int = 0
    rows: int = 0
    bytes_sent: int = 0  # array payload: each chunk's x (or a shared x once) and y
    bytes_received: int = 0  # scores
    restarts: int = 0
    retries: int = 0
    by_actor: list[int] = field(default_factory=list)  # rows scored per actor


Wire = Any  # np.ndarray, or (dtype, shape, bytes) for a small one
"""How an array travels: Ray serialises a small ``bytes`` object several times faster than a small
numpy array (measured: ~0.2 vs ~0.9 ms a task argument here), while a large array goes through
the object store and is read there without a copy."""


def _wire(a: np.ndarray) -> Wire:
    return (a.dtype.str, a.shape, a.tobytes()) if a.nbytes < PUT_BYTES else a


def _unwire(w: Wire) -> np.ndarray:
    if isinstance(w, tuple):
        dtype, shape, data = w
        return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape)
    return np.asarray(w)


def _split(total: int, parts: int) -> list[int]:
    """``parts`` sizes summing to ``total``, differing by at most one, the larger first."""
    return [total // parts + (i < total % parts) for i in range(parts)]


def _why(exc: BaseException) -> str:
    """One line saying why a Ray call failed."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if ln.startswith("The actor is dead because"):
            return ln.split(" Some common causes")[0][:300]
    return (lines[-1] if lines else type(exc).__name__)[:300]


def _host(t: Tensor, what: str) -> np.ndarray:
    """``t`` as a C-contiguous numpy array on the host (no copy for a contiguous CPU tensor)."""
    try:
        return np.ascontiguousarray(t.detach().cpu().numpy())
    except TypeError:
        raise ValueError(f"RayCritic sends numpy arrays, and {what}'s dtype {t.dtype} has none; "
                         "use float32 or float64 networks and inputs") from None


class RayCritic:
    """``critic(x: [B, *in], y: [N, B, *out]) -> [N, B]`` scored on ``actors`` Ray actors.

    Args:
        factory: picklable zero-argument callable returning the critic (each actor calls it once,
            and again after a restart), e.g. ``functools.partial(MyCritic, path)``.
        actors: number of actors (>= 1); a call with fewer rows uses only as many.
        address: Ray cluster to join (``"auto"``, ``"ray://host:10001"``); None starts Ray on
            this machine.  Used only when Ray is not initialised yet.
        chunks_per_actor: chunks each actor gets per call (>= 1); more pipelines transfer with
            scoring at Ray's per-task cost.
        timeout_s: a chunk not scored within this many seconds counts as a dead actor (None: wait).
        start_timeout_s: seconds the actors may take to start (factory included).
        actor_options: passed to Ray's ``.options()`` (``num_cpus``, ``resources``, ``runtime_env``).
        init_options: extra ``ray.init`` arguments (override the quiet local defaults).
    """

    def __init__(self, factory: CriticFactory, actors: int = 4, *, address: str | None = None,
                 chunks_per_actor: int = 1, timeout_s: float | None = None, start_timeout_s: float = 120.0,
                 actor_options: dict[str, Any] | None = None,
                 init_options: dict[str, Any] | None = None) -> None:
        _check_args(factory, actors, chunks_per_actor, timeout_s, start_timeout_s)
        ray = require_extra("ray", "ray", "cntrain.parallel.RayCritic")
        try:
            ray.cloudpickle.dumps(factory)
        except Exception as exc:
            raise ValueError(f"RayCritic: the factory {critic_name(factory)!r} cannot be pickled ({exc}); "
                             "pass a module-level function, class or functools.partial") from None
        self._ray, self.factory, self.actors = ray, factory, actors
        self.chunks_per_actor, self.timeout_s = chunks_per_actor, timeout_s
        self.start_timeout_s = start_timeout_s
        self.__qualname__ = f"RayCritic({critic_name(factory)})"
        if not ray.is_initialized():
            opts: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING,
                                    "log_to_driver": False}
            if address is None:  # Ray nices its workers to 15: the critic would run behind everything else
                opts["_system_config"] = {"worker_niceness": 0}
            else:
                opts["address"] = address
            ray.init(**{**opts, **(init_options or {})})
            _STARTED.append(True)
        self._remote = ray.remote(_Scorer).options(**(actor_options or {}))
        self._handles: list[Any] = [None] * actors
        self._where: list[str] = ["not started"] * actors
        self._generation = [0] * actors
        self.stats = _Stats(by_actor=[0] * actors)
        self._closed = False
        _OPEN.add(id(self))
        try:
            self._start(list(range(actors)))
        except BaseException:
            self.close()
            raise

    # -- actors ------------------------------------------------------------------------------
    def _name(self, i: int) -> str:
        return f"RayCritic actor {i} of {self.actors} ({self._where[i]})"

    def _start(self, which: list[int]) -> None:
        """(Re)build the actors ``which`` and wait until each has built its critic."""
        ray = self._ray
        for i in which:
            self._handles[i] = self._remote.remote(self.factory)
            self._generation[i] += 1
        for i in which:
            try:
                self._where[i] = ray.get(self._handles[i].where.remote(), timeout=self.start_timeout_s)
            except ray.exceptions.GetTimeoutError:
                raise CriticError(f"{self._name(i)} did not start within {self.start_timeout_s:g} s: the "
                                  "cluster may lack the resources asked in actor_options") from None
            except ray.exceptions.RayError as exc:
                raise CriticError(f"{self._name(i)}: the critic factory {critic_name(self.factory)!r} "
                                  f"failed: {_why(exc)}") from None

    def _restart(self, i: int) -> None:
        self._ray.kill(self._handles[i], no_restart=True)
        self.stats.restarts += 1
        self._start([i])

    # -- one call ----------------------------------------------------------------------------
    def _chunks(self, rows: int) -> list[_Chunk]:
        """Contiguous row ranges in order: ``actors`` equal shares (sizes differ by at most one
        row, the first actors take the extra rows), each cut into ``chunks_per_actor`` pieces;
        empty ones dropped (fewer rows than actors use the first actors)."""
        out, start = [], 0
        for a, share in enumerate(_split(rows, self.actors)):
            for k, size in enumerate(_split(share, self.chunks_per_actor)):
                if size:
                    out.append(_Chunk(start, start + size, a, k))
                start += size
        return out

    def _send(self, chunks: list[_Chunk], xs: np.ndarray, ys: np.ndarray) -> int:
        """Send every chunk, each actor's first chunk first, each one as soon as its arguments are
        made (the first actor scores while the next chunk is packed).  The fewest bytes: a chunk
        of fewer rows than ``B`` gets just its rows of ``x``, a longer one all of ``x`` (put in the
        object store once when large, and shared); each chunk gets its own rows of ``y``.
        Returns the bytes of the shared ``x`` (0 when none is)."""
        b = len(xs)
        whole = sum(c.stop - c.start >= b for c in chunks)
        shared = whole > 1 and xs.nbytes >= PUT_BYTES
        x_all = (self._ray.put(xs) if shared else _wire(xs)) if whole else None
        for c in sorted(chunks, key=lambda c: (c.piece, c.actor)):
            y_part = ys[c.start:c.stop]
            if c.stop - c.start >= b:
                c.args = (x_all, c.start, _wire(y_part))
                c.nbytes = (0 if shared else xs.nbytes) + y_part.nbytes
            else:
                x_rows = xs[np.arange(c.start, c.stop) % b]
                c.args, c.nbytes = (_wire(x_rows), 0, _wire(y_part)), x_rows.nbytes + y_part.nbytes
            self._submit(c)
        return xs.nbytes if shared else 0

    def _submit(self, c: _Chunk) -> None:
        c.generation = self._generation[c.actor]
        c.ref = self._handles[c.actor].score.remote(*c.args)

    def __call__(self, x: Tensor, y: Tensor) -> Tensor:
        """``x: [B, *in]``, ``y: [N, B, *out]`` -> scores ``[N, B]`` (the critic's dtype, y's device)."""
        if self._closed:
            raise RuntimeError("RayCritic is closed; build a new one")
        if y.dim() < 2 or x.dim() < 1 or x.shape[0] != y.shape[1]:
            raise ValueError(f"RayCritic expects x [B, ...] and y [N, B, ...], got x {tuple(x.shape)}, "
                             f"y {tuple(y.shape)}")
        n, b = y.shape[0], y.shape[1]
        xs, ys = _host(x, "x"), _host(y, "y").reshape(n * b, *y.shape[2:])
        chunks = self._chunks(n * b)
        shared = self._send(chunks, xs, ys)
        parts = [_unwire(w) for w in self._gather(chunks, n * b)]
        scores = np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)
        st = self.stats
        st.calls += 1
        st.rows += n * b
        st.bytes_sent += shared + sum(c.nbytes for c in chunks)
        st.bytes_received += scores.nbytes
        for c in chunks:
            st.by_actor[c.actor] += c.stop - c.start
        return torch.from_numpy(scores).view(n, b).to(y.device)

    def _gather(self, chunks: list[_Chunk], rows: int) -> list[Wire]:
        """The scores of every chunk in row order; dead actors restarted and their chunks retried once."""
        ray = self._ray
        try:  # the common case: one wait for everything
            return list(ray.get([c.ref for c in chunks], timeout=self.timeout_s))
        except ray.exceptions.GetTimeoutError:
            wait: float | None = 0.0  # timeout_s has passed: a chunk not scored yet is late
        except ray.exceptions.RayError:
            wait = self.timeout_s
        parts = []
        for c in chunks:
            while True:
                try:
                    parts.append(ray.get(c.ref, timeout=self.timeout_s if c.retried else wait))
                    break
                except ray.exceptions.RayTaskError as exc:  # the critic raised: not retried
                    raise CriticError(f"critic {critic_name(self.factory)!r} on {self._name(c.actor)} raised "
                                      f"{_why(exc)} (rows {c.start}..{c.stop - 1} of {rows})") from None
                except ray.exceptions.RayError as exc:  # the actor died, hung, or its node was lost
                    why = (f"no answer within timeout_s={self.timeout_s:g} s"
                           if isinstance(exc, ray.exceptions.GetTimeoutError) else _why(exc))
                    if c.retried:
                        raise CriticError(f"{self._name(c.actor)} failed twice on rows "
                                          f"{c.start}..{c.stop - 1} of {rows}, restarted in between: "
                                          f"{why}") from None
                    if c.generation == self._generation[c.actor]:  # not yet replaced in this call
                        log.warning("%s failed (%s); restarting it", self._name(c.actor), why)
                        self._restart(c.actor)
                    c.retried = True
                    self.stats.retries += 1
                    self._submit(c)
        return parts

    # -- life ----------------------------------------------------------------------------------
    def close(self) -> None:
        """End the actors, and Ray itself if a RayCritic started it and none is left open
        (idempotent)."""
        if self._closed:
            return
        self._closed = True
        _OPEN.discard(id(self))
        for h in self._handles:
            if h is not None and self._ray.is_initialized():  # Ray may have been shut down outside
                self._ray.kill(h, no_restart=True)
        self._handles = [None] * self.actors
        if _STARTED and not _OPEN and self._ray.is_initialized():
            self._ray.shutdown()
            _STARTED.clear()

    def __enter__(self) -> RayCritic:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RayCritic({critic_name(self.factory)}, actors={self.actors})"


def _check_args(factory: Any, actors: Any, chunks_per_actor: Any, timeout_s: Any,
                start_timeout_s: Any) -> None:
    """The arguments of :class:`RayCritic`, checked before Ray starts."""
    if not callable(factory):
        raise ValueError(f"RayCritic needs a critic factory, a zero-argument callable that returns the "
                         f"critic (e.g. functools.partial(MyCritic, ...)), got {type(factory).__name__}")
    try:
        inspect.signature(factory).bind()
    except TypeError:
        raise ValueError(f"RayCritic's factory {critic_name(factory)!r} must take no arguments (it builds "
                         "the critic in each actor); to run a critic you already have, pass lambda: critic"
                         ) from None
    except ValueError:  # no signature (a builtin): tried in the actors
        pass
    for name, value in (("actors", actors), ("chunks_per_actor", chunks_per_actor)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"RayCritic: {name} must be an integer >= 1, got {value!r}")
    for name, value in (("timeout_s", timeout_s), ("start_timeout_s", start_timeout_s)):
        if value is None and name == "timeout_s":
            continue
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (number and value > 0 and math.isfinite(value)):
            raise ValueError(f"RayCritic: {name} must be a number of seconds > 0, got {value!r}")
