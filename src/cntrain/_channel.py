"""RayCritic's data path: numpy chunks over one TCP connection per actor (``transport="socket"``).

Ray places, starts, restarts and ends the actors; the rows and scores of every call travel over
a plain socket between the driver and each actor instead of as Ray tasks, because a Ray actor
call costs milliseconds of latency on a small machine (submission, scheduling, the reply) where
a socket round trip costs tens of microseconds (docs/scale.md has both measured).

The wire carries data only, never pickles: a frame is a fixed header (magic, call id, kind,
offset, array count) and each array as its dtype (numeric kinds only), shape and raw bytes.  A
connection must first present the 32-byte token the driver gave the actor through Ray, so
nothing else on the network can feed the critic.  The actor scores its frames in order; a next
chunk waits in the socket's buffers while the current one is scored.
"""

from __future__ import annotations

import hmac
import math
import socket
import struct
import threading
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["CriticRaised", "Link", "LinkDead", "LinkTimeout", "serve", "MAX_ARRAY_BYTES", "TOKEN_BYTES",
           "TOKEN_TIMEOUT_S"]

TOKEN_BYTES = 32
_MAGIC = b"CNTc"
_HEAD = struct.Struct("<4sQBqI")  # magic, call id, kind, offset, number of arrays
_REQUEST, _SCORES, _ERROR, _REUSE_X = 0, 1, 2, 3  # kinds: rows to score (x, y), scores, error text, y only
_ARRAY = struct.Struct("<8sBQ")  # dtype string, ndim, nbytes (then ndim uint64 sizes, then the bytes)
_KINDS = "biufc"  # numeric dtypes only
MAX_ARRAY_BYTES = 1 << 34
"""The largest array a frame may announce (16 GiB): a header is checked before any allocation."""
TOKEN_TIMEOUT_S = 10.0
"""Seconds a new connection has to present its token (a silent peer must not hold the actor)."""


class LinkDead(Exception):
    """The connection to an actor broke (the actor died, or its node went)."""


class LinkTimeout(LinkDead):
    """The actor did not answer (or take a chunk) in time: it hangs or is too slow."""


def _recv_exact(sock: socket.socket, n: int) -> bytearray:
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        k = sock.recv_into(view[got:])
        if k == 0:
            raise EOFError("connection closed")
        got += k
    return buf


def _send_frame(sock: socket.socket, call: int, kind: int, offset: int, arrays: Sequence[np.ndarray]) -> None:
    parts: list[bytes | memoryview] = [_HEAD.pack(_MAGIC, call, kind, offset, len(arrays))]
    for a in arrays:
        a = np.ascontiguousarray(a)
        if a.dtype.kind not in _KINDS:
            raise TypeError(f"RayCritic sends numeric arrays only, got dtype {a.dtype}")
        parts.append(_ARRAY.pack(a.dtype.str.encode(), a.ndim, a.nbytes))
        parts.append(struct.pack(f"<{a.ndim}Q", *a.shape))
        parts.append(a.data.cast("B"))
    sock.sendall(b"".join(parts))  # one write: no small-packet round trips


_COUNTS = {_REQUEST: 2, _SCORES: 1, _ERROR: 1, _REUSE_X: 1}  # arrays per frame kind


def _recv_frame(sock: socket.socket) -> tuple[int, int, int, list[np.ndarray]]:
    """One frame; anything that is not a well-formed one raises ``EOFError`` before allocating."""
    magic, call, kind, offset, count = _HEAD.unpack(_recv_exact(sock, _HEAD.size))
    if magic != _MAGIC or _COUNTS.get(kind) != count:
        raise EOFError("not a RayCritic frame")
    arrays = []
    for _ in range(count):
        dtype_s, ndim, nbytes = _ARRAY.unpack(_recv_exact(sock, _ARRAY.size))
        try:
            dtype = np.dtype(dtype_s.rstrip(b"\0").decode("ascii"))
        except (TypeError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
            raise EOFError(f"refused dtype {dtype_s!r}") from exc
        if dtype.kind not in _KINDS or ndim > 32 or nbytes > MAX_ARRAY_BYTES:
            raise EOFError(f"refused dtype {dtype} / ndim {ndim} / {nbytes} bytes")
        shape = struct.unpack(f"<{ndim}Q", _recv_exact(sock, 8 * ndim))
        if math.prod(shape) * dtype.itemsize != nbytes:  # exact integers: no wrap-around
            raise EOFError("array size does not match its shape")
        arrays.append(np.frombuffer(_recv_exact(sock, nbytes), dtype=dtype).reshape(shape))
    return call, kind, offset, arrays


Score = Callable[[np.ndarray, int, np.ndarray], np.ndarray]
"""``score(x: [M, *in], offset, y: [R, *out]) -> [R]``: the actor's chunk scorer."""


def serve(score: Score, token: bytes, host: str) -> int:
    """Listen on ``host`` (an ephemeral port, returned) and score every request of every
    connection that presents ``token``, one connection at a time, in order, on daemon threads."""
    listener = socket.create_server((host, 0))
    threading.Thread(target=_accept_loop, args=(listener, score, token), daemon=True,
                     name="cntrain-critic-accept").start()
    return int(listener.getsockname()[1])


def _accept_loop(listener: socket.socket, score: Score, token: bytes) -> None:
    while True:
        conn, _ = listener.accept()
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(TOKEN_TIMEOUT_S)
            if hmac.compare_digest(bytes(_recv_exact(conn, TOKEN_BYTES)), token):
                conn.settimeout(None)
                _serve_connection(conn, score)
        except Exception:  # noqa: BLE001 - whatever a peer sends, the loop serves the next connection
            pass
        finally:
            conn.close()


def _serve_connection(conn: socket.socket, score: Score) -> None:
    """Score the connection's frames in order on this thread until it closes.  (A reader thread
    handing frames to a scoring thread cost about 0.6 ms more a call here: one more wake-up.)"""
    x = np.zeros((0,))
    while True:
        try:
            call, kind, offset, arrays = _recv_frame(conn)
        except (OSError, EOFError):
            return
        if kind == _REQUEST:
            x, y = arrays
        elif kind == _REUSE_X:  # this call's x came with the connection's previous chunk
            (y,) = arrays
        else:
            return
        try:
            reply, out = _SCORES, [score(x, offset, y)]
        except Exception as exc:  # the critic's own error: named on the driver, not retried
            reply, out = _ERROR, [np.frombuffer(f"{type(exc).__name__}: {exc}".encode()[:4000], np.uint8)]
        try:
            _send_frame(conn, call, reply, 0, out)
        except OSError:
            return


class CriticRaised(Exception):
    """The critic raised inside the actor; the message is its ``Type: text``."""


class Link:
    """The driver's end of one actor's connection."""

    def __init__(self, host: str, port: int, token: bytes, connect_timeout_s: float) -> None:
        self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.sendall(token)
        self.x_call = -1  # the call whose x the actor holds

    def send(self, call: int, x: np.ndarray | None, offset: int, y: np.ndarray,
             timeout_s: float | None) -> None:
        """Ask for the scores of ``y``'s rows; ``x`` None: the same ``x`` as this link's previous
        chunk of this call."""
        try:
            self.sock.settimeout(timeout_s)
            if x is None:
                _send_frame(self.sock, call, _REUSE_X, offset, [y])
            else:
                _send_frame(self.sock, call, _REQUEST, offset, [x, y])
                self.x_call = call
        except TimeoutError:
            raise LinkTimeout(f"no chunk taken within timeout_s={timeout_s:g} s") from None
        except OSError as exc:
            raise LinkDead(f"sending failed ({type(exc).__name__}: {exc})") from None

    def receive(self, call: int, timeout_s: float | None) -> np.ndarray:
        """The scores of the next chunk of ``call`` (replies of older, interrupted calls are
        skipped); raises :class:`LinkDead` or :class:`CriticRaised`."""
        try:
            self.sock.settimeout(timeout_s)
            while True:
                got, kind, _, arrays = _recv_frame(self.sock)
                if got == call:
                    break
        except TimeoutError:
            raise LinkTimeout(f"no answer within timeout_s={timeout_s:g} s") from None
        except (OSError, EOFError) as exc:
            raise LinkDead(f"connection lost ({type(exc).__name__}: {exc})") from None
        if kind == _ERROR:
            raise CriticRaised(arrays[0].tobytes().decode(errors="replace"))
        return arrays[0]

    def close(self) -> None:
        self.sock.close()
