"""The actor side of :class:`cntrain.parallel.RayCritic`: the Ray actor that builds one critic and
scores chunks of rows (as Ray calls or over its socket), and how arrays travel as Ray call
arguments."""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ._channel import serve
from .core.critic import CriticError, critic_name

__all__ = ["PUT_BYTES", "CriticFactory", "Scorer", "Wire", "node_ip", "unwire", "wire"]

CriticFactory = Callable[[], Callable[[Tensor, Tensor], Tensor]]
"""A picklable zero-argument callable that builds a critic (called once in every actor)."""

PUT_BYTES = 100 * 1024  # x at least this large is ray.put once (Ray inlines smaller task arguments)

Wire = Any  # np.ndarray, or (dtype, shape, bytes) for a small one
"""How an array travels: Ray serialises a small ``bytes`` object several times faster than a small
numpy array (measured: ~0.2 vs ~0.9 ms a task argument here), while a large array goes through
the object store and is read there without a copy."""


def wire(a: np.ndarray) -> Wire:
    return (a.dtype.str, a.shape, a.tobytes()) if a.nbytes < PUT_BYTES else a


def unwire(w: Wire) -> np.ndarray:
    if isinstance(w, tuple):
        dtype, shape, data = w
        return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape)
    return np.asarray(w)


class Scorer:
    """The Ray actor: one critic built by ``factory()``, scoring chunks of flattened rows, sent
    as Ray calls (:meth:`score`) or, given a ``token``, over a socket it listens on
    (:mod:`cntrain._channel`)."""

    def __init__(self, factory: CriticFactory, token: bytes | None = None, driver_ip: str = "") -> None:
        self.critic = factory()
        if not callable(self.critic):
            raise TypeError(f"the critic factory returned {type(self.critic).__name__}, not a critic")
        self.address: tuple[str, int] | None = None
        if token is not None:  # on the driver's node: loopback only; elsewhere the node's address
            ip = node_ip()
            host = "127.0.0.1" if ip == driver_ip else ip
            self.address = (host, serve(self.score_rows, token, host))

    def where(self) -> tuple[str, tuple[str, int] | None]:
        """``pid P on HOST`` (for error messages) and the socket's (host, port), if it listens."""
        return f"pid {os.getpid()} on {socket.gethostname()}", self.address

    def score(self, x_wire: Wire, offset: int, y_wire: Wire) -> Wire:
        """:meth:`score_rows` as a Ray call."""
        return wire(self.score_rows(unwire(x_wire), offset, unwire(y_wire)))

    def score_rows(self, x: np.ndarray, offset: int, y: np.ndarray) -> np.ndarray:
        """One chunk of R rows: ``y: [R, *out]``, their inputs ``x[(offset + r) % len(x)]`` for
        ``r < R`` (``x: [M, *in]``, all of it or just the chunk's rows) -> scores ``[R]`` from
        ``critic(x_rows: [R, *in], y: [1, R, *out])``."""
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
        return np.ascontiguousarray(s.detach().cpu().numpy().reshape(-1))


def node_ip() -> str:
    import ray

    return str(ray.util.get_node_ip_address())
