"""The connections peers hold to our bound ZeroMQ sockets, and a way to drop just one of them.

libzmq holds every part of a peer's multipart message until the last part arrives, and no option bounds the parts'
number (:mod:`onmodel.memory`): when memory grows past its budget, some peer is sending a message that does not end,
or does not end soon. Closing every socket frees it but costs every other peer its connection. This finds the
offender instead: a socket monitor reports each accepted connection with its file descriptor, and the kernel's receive
queue of that descriptor (``FIONREAD``) says who is writing: a peer streaming megabytes keeps its queue full, a 60 Hz
driver's few hundred bytes are read within microseconds. ``shutdown(2)`` of the busiest descriptor makes libzmq see
the connection end; it closes it and frees the unfinished message, and the other connections never notice.
"""

from __future__ import annotations

import fcntl
import logging
import os
import socket
import struct
import termios
import time
from collections import deque
from dataclasses import dataclass, field

import zmq
from zmq.utils.monitor import recv_monitor_message

log = logging.getLogger(__name__)

#: Receive-queue samples kept per connection (at most one every :data:`SAMPLE_INTERVAL_NS`): the recent past a choice
#: looks at.
SAMPLES_KEPT = 32
SAMPLE_INTERVAL_NS = 5_000_000
#: Bytes queued over the kept samples that make a connection a stream: a 60 Hz driver's frames (about 300 bytes,
#: read within microseconds) stay far below even if every sample caught one; a peer writing megabytes keeps its
#: kernel buffer (hundreds of KiB) full.
STREAMING_BYTES = 256 * 1024
#: A process whose ipc connection was dropped has its new ones dropped on arrival for this long, doubled at each
#: further drop up to :data:`BAN_MAX_S` (libzmq peers reconnect within 100 ms: without it an offender is back at once,
#: and the CPU its stream costs the machine is what the other peers pay). Forgotten after a calm :data:`BAN_MAX_S`.
BAN_FIRST_S = 2.0
BAN_MAX_S = 60.0
_EVENTS = zmq.EVENT_ACCEPTED | zmq.EVENT_DISCONNECTED | zmq.EVENT_CLOSED


@dataclass
class _Connection:
    sock: zmq.Socket
    local: object  # getsockname() when it was accepted: a reused descriptor would answer something else
    pid: int | None  # the peer process of an ipc connection (SO_PEERCRED); None over TCP
    queued: deque[int] = field(default_factory=lambda: deque(maxlen=SAMPLES_KEPT))


def _queued_bytes(fd: int) -> int:
    """Bytes waiting in the kernel for the reader of ``fd`` (OSError once it is closed)."""
    return int(struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0])


def _identify(fd: int) -> tuple[object, int | None]:
    """(local address, peer pid or None) of connection ``fd``."""
    with socket.socket(fileno=os.dup(fd)) as s:
        pid = None
        if s.family == socket.AF_UNIX:
            pid = struct.unpack("3i", s.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))[0]
        return s.getsockname(), pid


@dataclass
class _Ban:
    until_ns: int
    strikes: int


class PeerConnections:
    """Accepted connections of the watched sockets, by file descriptor, with their recent receive queues."""

    def __init__(self) -> None:
        self._monitors: dict[zmq.Socket, zmq.Socket] = {}
        self._connections: dict[int, _Connection] = {}
        self._bans: dict[int, _Ban] = {}
        self._next_sample_ns = 0
        #: Connections dropped on arrival because their process was dropped a moment before.
        self.refused = 0

    def watch(self, sock: zmq.Socket) -> zmq.Socket:
        """Learn ``sock``'s connections from now on (call before peers can connect: before bind). Returns the monitor
        socket: a poller that waits on it wakes for each new connection, so a refused process is dropped at once."""
        self._monitors[sock] = monitor = sock.get_monitor_socket(_EVENTS)
        return monitor

    def forget(self) -> None:
        """Stop watching every socket, before they close (a monitor socket left open hangs ``Context.term``)."""
        for sock, monitor in self._monitors.items():
            if not sock.closed:
                sock.disable_monitor()
            monitor.close(linger=0)
        self._monitors.clear()
        self._connections.clear()

    def __len__(self) -> int:
        return len(self._connections)

    def sample(self, now_ns: int | None = None) -> None:
        """Take in the monitors' news (refusing the connections of processes dropped a moment ago) and, at most every
        :data:`SAMPLE_INTERVAL_NS`, one receive-queue sample a connection (a few microseconds for a handful of
        peers)."""
        self._read_events()
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        if now_ns < self._next_sample_ns:
            return
        self._next_sample_ns = now_ns + SAMPLE_INTERVAL_NS
        for fd in list(self._connections):
            self._sample_one(fd)

    def _read_events(self) -> None:
        for sock, monitor in self._monitors.items():
            while monitor.poll(0):
                event = recv_monitor_message(monitor, zmq.NOBLOCK)
                fd = int(event["value"])
                if event["event"] != zmq.EVENT_ACCEPTED:
                    self._connections.pop(fd, None)
                    continue
                try:
                    self._connections[fd] = conn = _Connection(sock, *_identify(fd))
                except OSError:  # already gone again
                    self._connections.pop(fd, None)
                    continue
                ban = self._bans.get(conn.pid) if conn.pid is not None else None
                if ban is not None and time.monotonic_ns() < ban.until_ns and self._shutdown(fd):
                    self.refused += 1

    def _sample_one(self, fd: int) -> None:
        try:
            self._connections[fd].queued.append(_queued_bytes(fd))
        except OSError:
            self._connections.pop(fd, None)

    def streaming(self) -> int | None:
        """The descriptor of the connection with the most bytes queued over its recent samples (a fresh one
        included), when that is at least :data:`STREAMING_BYTES`; None when no one streams, and no one can be named."""
        self._read_events()
        for fd in list(self._connections):
            self._sample_one(fd)
        scores = {fd: sum(c.queued) for fd, c in self._connections.items()}
        busiest = max(scores, key=scores.__getitem__, default=None)
        return busiest if busiest is not None and scores[busiest] >= STREAMING_BYTES else None

    def drop(self, fd: int) -> bool:
        """End connection ``fd``: libzmq sees it closed and frees what that peer held; its process's next ipc
        connections are dropped on arrival for a while. False when ``fd`` is no longer that connection (it closed,
        and the number may belong to something else now)."""
        conn = self._connections.get(fd)
        if conn is None or not self._shutdown(fd):
            return False
        if conn.pid is not None and conn.pid != os.getpid():  # never the daemon's own process (tests, embedders)
            now = time.monotonic_ns()
            self._bans = {pid: b for pid, b in self._bans.items() if now - b.until_ns <= BAN_MAX_S * 1e9}
            ban = self._bans.get(conn.pid)
            calm = ban is None or now - ban.until_ns > BAN_MAX_S * 1e9
            strikes = 1 if calm or ban is None else ban.strikes + 1
            self._bans[conn.pid] = _Ban(now + int(min(BAN_MAX_S, BAN_FIRST_S * 2 ** (strikes - 1)) * 1e9), strikes)
        return True

    def _shutdown(self, fd: int) -> bool:
        conn = self._connections.pop(fd, None)
        if conn is None:
            return False
        try:
            with socket.socket(fileno=os.dup(fd)) as s:
                if s.getsockname() != conn.local:
                    return False
                s.shutdown(socket.SHUT_RDWR)  # on the shared socket, not just this duplicate descriptor
        except OSError:
            return False
        return True
