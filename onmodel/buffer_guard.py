"""A budget on what peers' unfinished multipart messages hold inside libzmq: the memory guard says when it is spent,
the peer connections say who spent it.

Past the budget the connection of the peer streaming into ZeroMQ is dropped (the others keep theirs); only when no
peer can be named, and memory is still over once freed memory went back to the system, does the owner reset its
sockets (a peer dripping an endless message slowly: rare, as the budget takes long to fill). Used by every service
that binds sockets for others to write to: call :meth:`BufferGuard.check` on each turn of the loop.
"""

from __future__ import annotations

import time
from typing import Literal

import zmq

from onmodel.memory import MemoryGuard
from onmodel.peers import PeerConnections

#: How often resident memory is compared with the budget (a /proc read): often enough that a peer streaming hundreds
#: of MB/s is caught within a few MB of it.
CHECK_S = 0.01
#: After dropping a peer, how long libzmq's I/O thread gets to free what it held before memory is judged again.
DROP_SETTLE_S = 0.05
#: How long memory must stay over budget, with no peer to name, before the sockets are reset.
RESET_AFTER_NS = 500_000_000

#: What :meth:`BufferGuard.check` did: nothing needed, a streaming peer's connection dropped, or the owner must now
#: close its sockets (after :meth:`PeerConnections.forget`: a monitor left open hangs ``Context.term``) and bind them
#: again, then call :meth:`BufferGuard.reset_done`.
Action = Literal["ok", "dropped", "reset"]


class BufferGuard:
    """Memory budget plus peer connections of the sockets :meth:`watch` was given."""

    def __init__(self, budget_bytes: int, check_s: float = CHECK_S) -> None:
        self.memory = MemoryGuard(budget_bytes, check_s)
        self.peers = PeerConnections()
        self._over_since_ns: int | None = None

    def watch(self, sock: zmq.Socket) -> zmq.Socket:
        """Learn ``sock``'s connections (before it binds); returns the monitor socket to poll beside it."""
        return self.peers.watch(sock)

    def check(self) -> Action:
        """Sample the connections; past the budget, drop the streaming peer or say the sockets must be reset."""
        self.peers.sample()
        verdict = self.memory.check()
        if verdict == "ok":
            self._over_since_ns = None
            return "ok"
        fd = self.peers.streaming()
        if fd is not None and self.peers.drop(fd):
            self.memory.settle(DROP_SETTLE_S)
            return "dropped"
        if verdict == "over_trimmed":
            # what is transient (a dropped peer's memory not freed yet, a complete message not drained yet) passes
            now = time.monotonic_ns()
            self._over_since_ns = self._over_since_ns or now
            if now - self._over_since_ns >= RESET_AFTER_NS:
                self._over_since_ns = None
                return "reset"
        return "ok"

    def reset_done(self) -> None:
        """The sockets were closed (freeing what peers held) and bound again: today's size is the new baseline."""
        self.memory.rebase()
