"""onmodel.net over real sockets: the loopback rule, and JsonRequester's one timeout error and socket reset."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest
import zmq

from onmodel.errors import ConfigError, OnmodelError, RequestError, RequestTimeout
from onmodel.net import JsonRequester, is_local


@pytest.mark.parametrize("endpoint, local", [
    ("ipc:///tmp/x", True), ("inproc://x", True), ("tcp://127.0.0.1:5", True), ("tcp://[::1]:5", True),
    ("tcp://localhost:5", True), ("tcp://0.0.0.0:5", False), ("tcp://*:5", False), ("tcp://10.1.2.3:5", False),
    ("udp://127.0.0.1:5", False), ("tcp://eth0;127.0.0.1:5", True),
])
def test_is_local(endpoint: str, local: bool) -> None:
    assert is_local(endpoint) is local


def test_an_endpoint_without_transport_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="lacks a transport"):
        is_local("127.0.0.1:5")


class _Rep:
    """A REP socket on an ephemeral port answering each request with ``answer(request_bytes)`` (None: stay silent
    for that one)."""

    def __init__(self, answer: Callable[[bytes], bytes | None]) -> None:
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.ROUTER)  # ROUTER: it may skip a reply and still serve the next request
        self.sock.setsockopt(zmq.LINGER, 0)
        port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.endpoint = f"tcp://127.0.0.1:{port}"
        self.answer, self.stop = answer, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            if self.sock.poll(50):
                ident, empty, data = self.sock.recv_multipart()
                out = self.answer(data)
                if out is not None:
                    self.sock.send_multipart([ident, empty, out])

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.sock.close()
        self.ctx.term()


def test_a_missing_reply_raises_the_one_timeout_error_and_the_next_request_works() -> None:
    seen: list[bytes] = []

    def answer(data: bytes) -> bytes | None:
        seen.append(data)
        return None if b"slow" in data else b'{"ok": true}'

    rep = _Rep(answer)
    try:
        with JsonRequester(rep.endpoint, 0.2, peer="the test service", hint="is it up?") as req:
            with pytest.raises(RequestTimeout) as err:
                req.request({"op": "slow"})
            assert isinstance(err.value, TimeoutError) and isinstance(err.value, OnmodelError)
            assert "the test service" in str(err.value) and "is it up?" in str(err.value)
            assert req.request({"op": "fast"}) == {"ok": True}  # a fresh socket: REQ's lock-step is not stuck
    finally:
        rep.close()
    assert len(seen) == 2


def test_a_reply_that_is_not_json_is_a_request_error() -> None:
    rep = _Rep(lambda data: b"\xff not json")
    try:
        with JsonRequester(rep.endpoint, 2.0) as req, pytest.raises(RequestError) as err:
            req.request({"op": "ping"})
        assert err.value.code == "bad_reply"
    finally:
        rep.close()
