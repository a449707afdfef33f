"""ZeroMQ helpers every onmodel process shares: the loopback rule for binds, binding without stealing a live ipc
socket, and a JSON REQ client.

The daemon's control channel, the refinement service and the driver host's command forwarding all speak JSON over
REQ/REP (:mod:`onmodel.rpc`); this is the one client side of that, so timeouts behave the same everywhere: no reply
in time raises :class:`~onmodel.errors.RequestTimeout`.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zmq

from onmodel.errors import ConfigError, RequestError, RequestTimeout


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
    ``peer`` names what answers there and ``hint`` what to check, for the timeout's message.
    """

    def __init__(self, endpoint: str, timeout_s: float, context: zmq.Context | None = None,
                 configure: Callable[[zmq.Socket], None] | None = None, *, peer: str = "the service",
                 hint: str = "") -> None:
        self.endpoint, self.peer, self.hint = endpoint, peer, hint
        self.timeout_s = timeout_s
        self._ctx = context or zmq.Context.instance()
        self._configure = configure
        self._sock: zmq.Socket | None = None

    def exchange(self, data: bytes, timeout_s: float | None = None) -> bytes:
        """Send ``data`` and return the reply's bytes; RequestTimeout when none came within the timeout."""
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
            raise RequestTimeout(f"no reply from {self.peer} at {self.endpoint} within {timeout * 1000:.0f} ms"
                                 + (f" ({self.hint})" if self.hint else ""))
        return self._sock.recv()

    def request(self, message: dict[str, Any], timeout_s: float | None = None) -> Any:
        """Send ``message`` as JSON and return the decoded reply. RequestTimeout when none came in time;
        RequestError (code ``bad_reply``) when the reply is not JSON."""
        return self.request_bytes(json.dumps(message).encode(), timeout_s)

    def request_bytes(self, data: bytes, timeout_s: float | None = None) -> Any:
        """As :meth:`request`, for a message already encoded (or deliberately malformed, in tests and tools)."""
        reply = self.exchange(data, timeout_s)
        try:
            return json.loads(reply)
        except (UnicodeDecodeError, ValueError, RecursionError) as err:
            raise RequestError("bad_reply", f"the reply from {self.endpoint} is not JSON: {err}") from None

    def close(self) -> None:
        """Close the socket; safe to call twice."""
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None

    def __enter__(self) -> JsonRequester:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def bind_all(sock: zmq.Socket, endpoints: list[str]) -> list[str]:
    """Bind every endpoint; ConfigError naming the one that failed (in use, bad path...). Returns the bound names.

    ZeroMQ binds an ``ipc://`` path by unlinking whatever is there, so a second process would silently take a live
    one's socket (the first keeps running, unreachable): a path something answers on is refused instead.
    """
    bound = []
    # TCP first: a port in use fails loudly, before an ipc bind could unlink a live process's socket file.
    for ep in sorted(endpoints, key=lambda e: not e.startswith("tcp://")):
        if ep.startswith("ipc://"):
            path = Path(ep[len("ipc://"):])
            path.parent.mkdir(parents=True, exist_ok=True)
            if _ipc_in_use(path):
                raise ConfigError(f"cannot bind {ep}: another process is listening there (already running?)")
        try:
            sock.bind(ep)
        except zmq.ZMQError as err:
            raise ConfigError(f"cannot bind {ep}: {err.strerror}") from err
        bound.append(sock.getsockopt_string(zmq.LAST_ENDPOINT))
    return bound


def _ipc_in_use(path: Path) -> bool:
    """True when a process accepts connections on the Unix socket at ``path`` (ZeroMQ would silently steal it)."""
    if not path.exists():
        return False
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except OSError:
        return False  # a stale file left by a process that died: safe to rebind
    finally:
        probe.close()
    return True
