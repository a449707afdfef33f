"""One UDP destination on its own connected, non-blocking socket, which notices when nothing listens there.

A loopback target is sent from a socket bound to the loopback address, never to every interface, so nothing off the
machine can reach it.

A connected UDP socket receives the ICMP "port unreachable" a host answers to a datagram for a closed port, and the
next send fails with ECONNREFUSED (and the one after succeeds, until the next ICMP: refusals alternate with sends
while nothing listens). That is the only way a sender learns that its receiver (Unreal, VSeeFace...) is not
running, so it is said once in the log when refusals start and once when none came for ``RECOVERY_S``, and reported
per target in the daemon's stats; refused frames are counted as such, not as errors of the daemon.
"""

from __future__ import annotations

import errno
import logging
import socket
import time

from onmodel.net import is_loopback_host

log = logging.getLogger(__name__)

#: A target refused nothing for this long is listening again.
RECOVERY_S = 2.0


class UdpTarget:
    """Sends datagrams to ``host:port``; never raises on send. ``kind`` names the protocol in logs and stats."""

    def __init__(self, host: str, port: int, kind: str) -> None:
        self.host, self.port, self.kind = host, port, kind
        self.sent = self.errors = self.refused = 0
        self.listening = True  # until the OS says otherwise
        self._sock: socket.socket | None = None
        self._error_logged = False
        self._last_refused = 0.0
        try:
            family, type_, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
            sock = socket.socket(family, type_, proto)
            sock.setblocking(False)
            if is_loopback_host(str(addr[0])):  # never bound to every interface for a loopback receiver
                sock.bind(("::1" if family == socket.AF_INET6 else "127.0.0.1", 0))
            sock.connect(addr)
            self._sock = sock
        except (OSError, UnicodeError) as err:  # an unresolvable host: the target stays silent, and says why once
            log.warning("%s target %s:%d unusable (%s): its packets are counted as errors", kind, host, port, err)

    @property
    def name(self) -> str:
        return f"{self.host}:{self.port}"

    def send(self, data: bytes) -> bool:
        """Send one datagram; False when it was not sent (refused, buffer full, no socket). ``listening`` turns
        false at the first refusal and true again after ``RECOVERY_S`` without one."""
        if self._sock is None:
            self.errors += 1
            return False
        try:
            self._sock.send(data)
        except ConnectionRefusedError:
            self.refused += 1
            self._last_refused = time.monotonic()
            if self.listening:
                self.listening = False
                log.warning("%s target %s: nothing is listening there (connection refused); still sending, and "
                            "will say when it answers", self.kind, self.name)
            return False
        except OSError as err:
            self.errors += 1
            if not self._error_logged and err.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                self._error_logged = True
                log.warning("%s target %s: send failed (%s)", self.kind, self.name, err)
            return False
        self.sent += 1
        if not self.listening and time.monotonic() - self._last_refused > RECOVERY_S:
            self.listening = True
            log.info("%s target %s is listening again", self.kind, self.name)
        return True

    def bound(self) -> tuple[str, int] | None:
        """The local (address, port) the socket sends from; None without one."""
        return None if self._sock is None else self._sock.getsockname()[:2]

    def report(self) -> dict[str, object]:
        return {"target": self.name, "kind": self.kind, "sent": self.sent, "refused": self.refused,
                "errors": self.errors, "listening": self.listening}

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
