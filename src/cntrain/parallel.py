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

Transport: Ray starts, places, restarts and ends the actors, but by default (``transport="auto"``
or ``"socket"``) the rows and scores of every call do not travel as Ray calls: each actor listens
on a TCP port (loopback when it runs on the driver's node) and the driver keeps one connection
to each (:mod:`cntrain._channel`: numpy data only, never pickles, and a per-critic token).  A Ray
actor call costs milliseconds of scheduling and replies on a small machine; a socket round trip
costs tens of microseconds (docs/scale.md measures both).  ``transport="ray"`` sends the chunks
as Ray actor calls instead (small arrays as ``bytes``, large ones through the object store); a
Ray Client driver (``ray://``) always does, and ``"auto"`` falls back to it when an actor's port
cannot be reached when the critic is built.  Over the socket the critic is called on a thread of
the actor other than the one that built it: a critic bound to its thread (a CUDA device set with
``torch.cuda.set_device``, a GL context) wants ``transport="ray"``.  The token travels in clear
text, as Ray's own traffic does; it keeps other processes on the network from feeding the critic,
it does not encrypt.  Each chunk carries only what it needs: its own rows of ``y`` and, when it is
shorter than ``B``, just its rows of ``x``; longer chunks need all of ``x``, sent once per call
and actor (over Ray: ``ray.put`` once per call when large, and shared).  The actor copies its
chunk once (the critic may write into its arguments).  Chunks are sent every actor's first one
first, so the first actor scores while the next chunk is sent; ``chunks_per_actor > 1``
pipelines further, which pays off only where transfers are slow next to the per-chunk cost.

Faults: an actor that dies (a crash in the critic, ``ray.kill``, a lost node) or does not answer
within ``timeout_s`` is replaced by a new one built with ``factory()``, and its chunks are scored
again once; a second failure raises :class:`~cntrain.CriticError` naming the actor and the rows.
A critic that raises an exception is not retried (it is user code, deterministic): the error
names the actor and the exception.  No row is lost or reordered.  ``timeout_s`` bounds a whole
call (sending included), and starts again for the chunks resent to a restarted actor.  A call cut
short (an error, Ctrl-C) leaves no stale score behind: replies carry their call's number, and the
next call opens fresh connections (an actor first finishes the chunk it was scoring).

Ray is started on this machine on the first ``RayCritic`` unless it is already initialised
(``ray.init`` with no dashboard, quiet logging and worker processes at the driver's priority
instead of Ray's default niceness 15); ``address="ray://..."`` or ``"auto"`` joins a cluster.
:meth:`RayCritic.close` ends the actors, and Ray when a RayCritic started it and the last one closes.
"""

from __future__ import annotations

import inspect
import logging
import math
import secrets
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from ._channel import TOKEN_BYTES, CriticRaised, Link, LinkDead, LinkTimeout
from ._extras import require_extra
from ._ray_actor import PUT_BYTES, CriticFactory, Scorer, Wire, node_ip, unwire, wire
from .core.critic import CriticError, critic_name

__all__ = ["RayCritic", "CriticFactory"]

log = logging.getLogger("cntrain")

_OPEN: set[int] = set()  # ids of the RayCritics not closed yet
_STARTED: list[bool] = []  # [True] while Ray runs because a RayCritic started it
Transport = Literal["auto", "socket", "ray"]


@dataclass
class _Chunk:
    start: int
    stop: int
    actor: int
    piece: int  # its rank within the actor's share
    generation: int = 0  # the actor generation it was sent to
    retried: bool = False
    dead: LinkDead | None = None  # transport "socket": why sending it failed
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


class _Deadline:
    """Seconds left of one ``timeout_s`` for a whole call (None: no limit)."""

    def __init__(self, timeout_s: float | None) -> None:
        self.end = None if timeout_s is None else time.monotonic() + timeout_s

    def left(self) -> float | None:
        return None if self.end is None else max(1e-3, self.end - time.monotonic())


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
        transport: how rows and scores travel: ``"socket"``, a TCP connection from the driver to
            each actor (loopback on the driver's node), ``"ray"``, Ray actor calls, or ``"auto"``:
            the socket unless the driver is a Ray Client (``ray://``) or cannot reach an actor.
        chunks_per_actor: chunks each actor gets per call (>= 1); more pipelines transfer with
            scoring at the transport's per-chunk cost.
        timeout_s: a chunk not scored within this many seconds counts as a dead actor (None: wait).
        start_timeout_s: seconds the actors may take to start (factory included).
        actor_options: passed to Ray's ``.options()`` (``num_cpus``, ``resources``, ``runtime_env``).
        init_options: extra ``ray.init`` arguments (override the quiet local defaults).
    """

    def __init__(self, factory: CriticFactory, actors: int = 4, *, address: str | None = None,
                 transport: Transport = "auto", chunks_per_actor: int = 1, timeout_s: float | None = None,
                 start_timeout_s: float = 120.0, actor_options: dict[str, Any] | None = None,
                 init_options: dict[str, Any] | None = None) -> None:
        _check_args(factory, actors, chunks_per_actor, timeout_s, start_timeout_s)
        if transport not in ("auto", "socket", "ray"):
            raise ValueError(f"RayCritic: transport must be 'auto', 'socket' or 'ray', got {transport!r}")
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
        client = ray.util.client.ray.is_connected()  # a Ray Client driver cannot reach the actors' ports
        if transport == "socket" and client:
            raise ValueError("RayCritic: transport='socket' needs the driver inside the cluster; a Ray "
                             "Client (address='ray://...') reaches the actors only through Ray: use "
                             "transport='ray'")
        self.transport: Literal["socket", "ray"] = "ray" if transport == "ray" or client else "socket"
        self._auto = transport == "auto"
        self._token = secrets.token_bytes(TOKEN_BYTES)
        self._remote = ray.remote(Scorer).options(**(actor_options or {}))
        self._handles: list[Any] = [None] * actors
        self._links: list[Link | None] = [None] * actors
        self._addresses: list[tuple[str, int] | None] = [None] * actors
        self._where: list[str] = ["not started"] * actors
        self._generation = [0] * actors
        self._calls = 0
        self._fresh_links = False  # True after an interrupted call: reconnect before the next one
        self.stats = _Stats(by_actor=[0] * actors)
        self._closed = False
        _OPEN.add(id(self))
        try:
            self._start(list(range(actors)), may_fall_back=self._auto)
        except BaseException:
            self.close()
            raise

    # -- actors ------------------------------------------------------------------------------
    def _name(self, i: int) -> str:
        return f"RayCritic actor {i} of {self.actors} ({self._where[i]})"

    def _start(self, which: list[int], may_fall_back: bool = False) -> None:
        """(Re)build the actors ``which``, wait until each has built its critic, and connect
        (``may_fall_back``: to Ray calls for all actors where one's socket cannot be reached)."""
        ray = self._ray
        token = self._token if self.transport == "socket" else None
        for i in which:
            self._handles[i] = self._remote.remote(self.factory, token, node_ip())
            self._generation[i] += 1
        for i in which:
            try:
                self._where[i], self._addresses[i] = ray.get(self._handles[i].where.remote(),
                                                             timeout=self.start_timeout_s)
            except ray.exceptions.GetTimeoutError:
                raise CriticError(f"{self._name(i)} did not start within {self.start_timeout_s:g} s: the "
                                  "cluster may lack the resources asked in actor_options") from None
            except ray.exceptions.RayError as exc:
                raise CriticError(f"{self._name(i)}: the critic factory {critic_name(self.factory)!r} "
                                  f"failed: {_why(exc)}") from None
        for i in which:
            if self.transport == "socket":
                self._connect(i, may_fall_back)

    def _connect(self, i: int, may_fall_back: bool) -> None:
        """A new connection to actor ``i``'s socket; on failure, Ray calls for every actor if
        ``may_fall_back`` (``"auto"``, while the critic is being built), else a ``CriticError``."""
        try:
            self._link(i)
        except OSError as exc:
            host, port = self._addresses[i] or ("?", 0)
            if not may_fall_back:
                raise CriticError(f"{self._name(i)}: cannot connect to its socket {host}:{port} ({exc}); "
                                  "open the port range between the nodes or use transport='ray'") from None
            log.warning("%s: cannot connect to %s:%d (%s); RayCritic sends its rows as Ray calls instead",
                        self._name(i), host, port, exc)
            self.transport = "ray"
            self._close_links()

    def _link(self, i: int) -> None:
        if self._links[i] is not None:
            self._links[i].close()  # type: ignore[union-attr]
            self._links[i] = None
        host, port = self._addresses[i] or ("?", 0)
        self._links[i] = Link(host, port, self._token, min(30.0, self.start_timeout_s))

    def _close_links(self) -> None:
        for link in self._links:
            if link is not None:
                link.close()
        self._links = [None] * self.actors

    def _restart(self, i: int) -> None:
        self._ray.kill(self._handles[i], no_restart=True)
        self.stats.restarts += 1
        self._start([i])

    def _death(self, i: int, why: str) -> str:
        """Why actor ``i``'s connection broke: Ray's account of its death, when it has one."""
        try:
            self._ray.get(self._handles[i].where.remote(), timeout=5.0)
        except self._ray.exceptions.RayActorError as exc:
            return _why(exc)
        except self._ray.exceptions.RayError:
            pass
        return why

    def _raised(self, c: _Chunk, what: str, rows: int) -> CriticError:
        """The critic raised ``what`` (``Type: text``) on chunk ``c``: not retried."""
        return CriticError(f"critic {critic_name(self.factory)!r} on {self._name(c.actor)} raised {what} "
                           f"(rows {c.start}..{c.stop - 1} of {rows})")

    def _failed_twice(self, c: _Chunk, why: str, rows: int) -> CriticError:
        return CriticError(f"{self._name(c.actor)} failed twice on rows {c.start}..{c.stop - 1} of {rows}, "
                           f"restarted in between: {why}")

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
        if self.transport == "socket":
            parts, sent = self._call_sockets(chunks, xs, ys)
        else:
            shared = self._send(chunks, xs, ys)
            parts = [unwire(w) for w in self._gather(chunks, n * b)]
            sent = shared + sum(c.nbytes for c in chunks)
        scores = np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)
        st = self.stats
        st.calls += 1
        st.rows += n * b
        st.bytes_sent += sent
        st.bytes_received += scores.nbytes
        for c in chunks:
            st.by_actor[c.actor] += c.stop - c.start
        return torch.from_numpy(scores).view(n, b).to(y.device)

    # -- transport "socket" ------------------------------------------------------------------
    def _post(self, c: _Chunk, call: int, xs: np.ndarray, ys: np.ndarray, timeout_s: float | None) -> None:
        """Send chunk ``c`` on its actor's link: all of ``x`` once per call and actor for chunks of
        at least ``B`` rows (later ones reuse it), else just the chunk's rows of ``x``."""
        link, b = self._links[c.actor], len(xs)
        assert link is not None
        c.generation, c.dead = self._generation[c.actor], None
        y_part = ys[c.start:c.stop]
        if c.stop - c.start >= b:
            x_part, offset = (None if link.x_call == call else xs), c.start
        else:
            x_part, offset = xs[np.arange(c.start, c.stop) % b], 0
        c.nbytes = (0 if x_part is None else x_part.nbytes) + y_part.nbytes
        try:
            link.send(call, x_part, offset, y_part, timeout_s)
        except LinkDead as exc:
            c.dead = exc
        if x_part is not None and x_part is not xs:
            link.x_call = -1  # the actor now holds rows, not this call's x

    def _call_sockets(self, chunks: list[_Chunk], xs: np.ndarray,
                      ys: np.ndarray) -> tuple[list[np.ndarray], int]:
        """Every chunk sent (each actor's first chunk first), then its scores read in row order;
        a broken link's actor is restarted and its unread chunks sent again once."""
        if self._fresh_links:  # the previous call failed or was interrupted mid-transfer
            self._reconnect()
        self._calls += 1
        call, rows = self._calls, len(ys)
        deadline = _Deadline(self.timeout_s)
        finished = False
        try:
            for c in sorted(chunks, key=lambda c: (c.piece, c.actor)):
                self._post(c, call, xs, ys, deadline.left())
            parts: list[np.ndarray] = []
            for j, c in enumerate(chunks):
                while True:
                    try:
                        if c.dead is not None:
                            raise c.dead
                        parts.append(self._links[c.actor].receive(call, deadline.left()))  # type: ignore[union-attr]
                        break
                    except CriticRaised as exc:  # the critic raised: not retried
                        raise self._raised(c, str(exc), rows) from None
                    except LinkDead as exc:
                        why = str(exc) if isinstance(exc, LinkTimeout) else self._death(c.actor, str(exc))
                        if c.retried:
                            raise self._failed_twice(c, why, rows) from None
                        log.warning("%s failed (%s); restarting it", self._name(c.actor), why)
                        self._restart(c.actor)
                        deadline = _Deadline(self.timeout_s)  # the new actor's own time
                        again = [d for d in chunks[j:] if d.actor == c.actor]  # unread, sent to the old one
                        for d in again:
                            d.retried = True
                            self._post(d, call, xs, ys, deadline.left())
                        self.stats.retries += len(again)
            finished = True
            return parts, sum(c.nbytes for c in chunks)
        finally:
            if not finished:  # an error or Ctrl-C may leave frames half sent or unread
                self._fresh_links = True

    def _reconnect(self) -> None:
        """New connections to every actor (after a call cut short); a dead one is restarted, so
        that no token goes to a port its actor no longer holds."""
        ray = self._ray
        for i in range(self.actors):
            try:
                ray.get(self._handles[i].where.remote(), timeout=self.start_timeout_s)
                self._link(i)
            except (ray.exceptions.RayError, OSError):
                self._restart(i)
        self._fresh_links = False

    # -- transport "ray" ---------------------------------------------------------------------
    def _send(self, chunks: list[_Chunk], xs: np.ndarray, ys: np.ndarray) -> int:
        """Send every chunk as a Ray call, each actor's first chunk first, each one as soon as its
        arguments are made (the first actor scores while the next chunk is packed).  The fewest
        bytes: a chunk of fewer rows than ``B`` gets just its rows of ``x``, a longer one all of
        ``x`` (put in the object store once when large, and shared); each chunk gets its own rows
        of ``y``.  Returns the bytes of the shared ``x`` (0 when none is)."""
        b = len(xs)
        whole = sum(c.stop - c.start >= b for c in chunks)
        shared = whole > 1 and xs.nbytes >= PUT_BYTES
        x_all = (self._ray.put(xs) if shared else wire(xs)) if whole else None
        for c in sorted(chunks, key=lambda c: (c.piece, c.actor)):
            y_part = ys[c.start:c.stop]
            if c.stop - c.start >= b:
                c.args = (x_all, c.start, wire(y_part))
                c.nbytes = (0 if shared else xs.nbytes) + y_part.nbytes
            else:
                x_rows = xs[np.arange(c.start, c.stop) % b]
                c.args, c.nbytes = (wire(x_rows), 0, wire(y_part)), x_rows.nbytes + y_part.nbytes
            self._submit(c)
        return xs.nbytes if shared else 0

    def _submit(self, c: _Chunk) -> None:
        c.generation = self._generation[c.actor]
        c.ref = self._handles[c.actor].score.remote(*c.args)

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
                    raise self._raised(c, _why(exc), rows) from None
                except ray.exceptions.RayError as exc:  # the actor died, hung, or its node was lost
                    why = (f"no answer within timeout_s={self.timeout_s:g} s"
                           if isinstance(exc, ray.exceptions.GetTimeoutError) else _why(exc))
                    if c.retried:
                        raise self._failed_twice(c, why, rows) from None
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
        self._close_links()
        if _STARTED and not _OPEN and self._ray.is_initialized():
            self._ray.shutdown()
            _STARTED.clear()

    def __enter__(self) -> RayCritic:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RayCritic({critic_name(self.factory)}, actors={self.actors})"

    @property
    def actor_handles(self) -> tuple[Any, ...]:
        """The Ray actor of every slot (None once closed): to watch or kill one, e.g. to test a
        critic's recovery; a killed actor is restarted on the next call that needs it."""
        return tuple(self._handles)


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
