"""ZeroMQ helpers every onmodel process shares: the loopback rule for binds, and a JSON REQ client.

The daemon's control channel, the refinement service and the driver host's command forwarding all speak JSON over
REQ/REP; this is the one client side of that, so timeouts behave the same everywhere.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Callable
from typing import Any

import zmq

from onmodel.errors import ConfigError


def is_local(endpoint: str) -> bool:
    """True for ipc paths, inproc endpoints and tcp endpoints on a loopback address.

    An abstract ipc socket (``ipc://@name``) is not local in this sense: it has no file, so no permissions, and
    any process on the machine may connect to it.
    """
    scheme, sep, rest = endpoint.partition("://")
    if not sep:
        raise ConfigError(f"endpoint {endpoint!r} lacks a transport (e.g. 'tcp://127.0.0.1:5560' or 'ipc:///path')")
    if scheme == "ipc":
        return not rest.startswith("@")
    if scheme == "inproc":
        return True
    if scheme != "tcp":
        return False  # udp, pgm, ws...: network transports
    host = rest.rsplit(":", 1)[0].strip("[]")
    if ";" in host:  # "source;destination" syntax: judge the address bound to
        host = host.split(";")[-1]
    return is_loopback_host(host)


def is_loopback_host(host: str) -> bool:
    """True when ``host`` (a name or address) means this machine's loopback interface only."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    if host in ("*", "") or not host.replace("-", "").replace(".", "").isalnum():
        return False
    try:  # a host or interface name: local only if every address it resolves to is loopback
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


class JsonRequester:
    """One REQ socket to ``endpoint``, one request at a time.

    REQ is lock-step: a socket whose reply never came cannot send again, so a timed-out exchange closes it and the
    next one opens a fresh socket. ``configure`` is applied to each new socket before it connects (e.g. CURVE keys).
    """

    def __init__(self, endpoint: str, timeout_s: float, context: zmq.Context | None = None,
                 configure: Callable[[zmq.Socket], None] | None = None) -> None:
        self.endpoint = endpoint
        self.timeout_s = timeout_s
        self._ctx = context or zmq.Context.instance()
        self._configure = configure
        self._sock: zmq.Socket | None = None

    def exchange(self, data: bytes, timeout_s: float | None = None) -> bytes | None:
        """Send ``data`` and return the reply's bytes, or None when none came within the timeout."""
        if self._sock is None:
            self._sock = self._ctx.socket(zmq.REQ)
            self._sock.setsockopt(zmq.LINGER, 0)
            if self._configure is not None:
                self._configure(self._sock)
            self._sock.connect(self.endpoint)
        self._sock.send(data)
        timeout = self.timeout_s if timeout_s is None else timeout_s
        if not self._sock.poll(int(timeout * 1000), zmq.POLLIN):
            self.close()
            return None
        return self._sock.recv()

    def request(self, message: dict[str, Any], timeout_s: float | None = None) -> Any:
        """Send ``message`` as JSON; the decoded reply, or None on timeout. ValueError if the reply is not JSON."""
        reply = self.exchange(json.dumps(message).encode(), timeout_s)
        return None if reply is None else json.loads(reply)

    def close(self) -> None:
        """Close the socket; safe to call twice."""
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None

    def __enter__(self) -> JsonRequester:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
