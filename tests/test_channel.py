"""RayCritic's socket wire (cntrain._channel), in process: data-only frames, the token, order."""

from __future__ import annotations

import socket
import struct
import threading

import numpy as np
import pytest

from cntrain._channel import TOKEN_BYTES, CriticRaised, Link, LinkDead, serve

TOKEN = bytes(range(TOKEN_BYTES))


def rows_score(x: np.ndarray, offset: int, y: np.ndarray) -> np.ndarray:
    """``x[(offset + r) % len(x)] . y[r]`` per row r; a negative y raises."""
    if (y < 0).any():
        raise KeyError("no such joint")
    rows = (offset + np.arange(len(y))) % len(x)
    return (x[rows] * y).sum(-1)


@pytest.fixture(scope="module")
def port() -> int:
    return serve(rows_score, TOKEN, "127.0.0.1")


def test_rows_and_scores_travel_exactly_and_x_is_reused_within_a_call(port: int) -> None:
    link = Link("127.0.0.1", port, TOKEN, 5.0)
    g = np.random.default_rng(0)
    x, y = g.random((5, 3)), g.random((12, 3)).astype(np.float32)
    link.send(1, x, 0, y[:7], 5.0)
    link.send(1, None, 7, y[7:], 5.0)  # the same x as the previous chunk
    got = np.concatenate([link.receive(1, 5.0), link.receive(1, 5.0)])
    assert got.dtype == np.float64 and np.array_equal(got, rows_score(x, 0, y))
    link.close()


def test_an_older_calls_replies_are_skipped_and_errors_come_back_as_text(port: int) -> None:
    link = Link("127.0.0.1", port, TOKEN, 5.0)
    x, y = np.ones((2, 2)), np.ones((2, 2))
    link.send(1, x, 0, -y, 5.0)  # raises in the critic
    link.send(2, x, 0, y, 5.0)  # call 1 was given up: its reply is skipped
    assert np.array_equal(link.receive(2, 5.0), [2.0, 2.0])
    link.send(3, x, 0, -y, 5.0)
    with pytest.raises(CriticRaised, match="KeyError: 'no such joint'"):
        link.receive(3, 5.0)
    link.close()


def test_a_wrong_token_or_a_foreign_frame_is_refused_and_the_server_serves_on(port: int) -> None:
    intruder = Link("127.0.0.1", port, b"x" * TOKEN_BYTES, 5.0)
    intruder.send(1, np.ones((1, 1)), 0, np.ones((1, 1)), 5.0)
    with pytest.raises(LinkDead, match="connection lost"):
        intruder.receive(1, 5.0)
    raw = socket.create_connection(("127.0.0.1", port))
    raw.sendall(TOKEN + b"GET / HTTP/1.1\r\n\r\n" * 4)  # the right token, then no frame
    raw.settimeout(5.0)
    try:
        assert raw.recv(1) == b""  # closed
    except ConnectionResetError:  # or reset, with our bytes unread
        pass
    link = Link("127.0.0.1", port, TOKEN, 5.0)
    link.send(1, np.ones((1, 2)), 0, np.ones((1, 2)), 5.0)
    assert np.array_equal(link.receive(1, 5.0), [2.0])
    link.close()


def test_object_arrays_are_refused_on_sending_and_a_silent_peer_times_out() -> None:
    listener, held = socket.create_server(("127.0.0.1", 0)), []
    threading.Thread(target=lambda: held.append(listener.accept()), daemon=True).start()  # never answers
    link = Link("127.0.0.1", listener.getsockname()[1], TOKEN, 5.0)
    with pytest.raises(TypeError, match="numeric arrays only, got dtype object"):
        link.send(1, np.array([object()]), 0, np.ones((1, 1)), 5.0)
    link.send(2, np.ones((1, 1)), 0, np.ones((1, 1)), 5.0)
    with pytest.raises(LinkDead, match=r"no answer within timeout_s=0.2 s"):
        link.receive(2, 0.2)
    link.close()
    listener.close()


def test_a_silent_peer_or_a_malformed_frame_does_not_stop_the_server(monkeypatch: pytest.MonkeyPatch) -> None:
    import cntrain._channel as channel

    monkeypatch.setattr(channel, "TOKEN_TIMEOUT_S", 0.3)
    port = serve(rows_score, TOKEN, "127.0.0.1")
    silent = socket.create_connection(("127.0.0.1", port))  # connects, never sends its token
    bad = socket.create_connection(("127.0.0.1", port))
    head = channel._HEAD.pack(channel._MAGIC, 1, channel._REQUEST, 0, 2)
    huge = channel._ARRAY.pack(b"<f8", 2, 0) + struct.pack("<2Q", 2**32, 2**32)  # 2^64 elements in 0 bytes
    bad.sendall(TOKEN + head + huge)
    link = Link("127.0.0.1", port, TOKEN, 5.0)  # served once the other two are dropped
    link.send(1, np.ones((1, 2), np.complex64), 0, np.ones((1, 2), np.complex64), 5.0)  # numeric: complex too
    assert np.array_equal(link.receive(1, 5.0), [2.0 + 0j])
    link.close()
    silent.close()
    bad.close()
