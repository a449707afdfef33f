"""A bound on the memory ZeroMQ holds for peers, which no socket option gives.

libzmq keeps every part of a multipart message until its last part arrives, before the application can see any of
it, and ``ZMQ_MAXMSGSIZE`` bounds each part, not their number: one peer sending parts that never end grows the
process without limit (600 MiB in 3 s, measured on the daemon's input socket). Nothing of ours runs while that
happens, so the only bound there is from outside: watch the process's resident memory, and when it has grown past a
budget, close the sockets peers write to (libzmq frees what they held), bind them again, and hand the freed memory
back to the system. Well-behaved peers reconnect by themselves; the one that sent the endless message must start over.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import time

log = logging.getLogger(__name__)

_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes(pid: int | str = "self") -> int:
    """Resident set size of process ``pid`` (default: this one), from /proc/PID/statm."""
    with open(f"/proc/{pid}/statm", "rb") as fh:
        return int(fh.read().split()[1]) * _PAGE


def release_freed_memory() -> None:
    """Return freed heap pages to the system (glibc's malloc_trim); without it RSS stays at its peak."""
    name = ctypes.util.find_library("c")
    if name is None:
        return
    trim = getattr(ctypes.CDLL(name), "malloc_trim", None)
    if trim is not None:
        trim(0)


class MemoryGuard:
    """Says when resident memory has grown more than ``budget_bytes`` over its baseline; checks at most every
    ``interval_s`` (a /proc read, a few microseconds). :meth:`rebase` takes the current size as the new baseline;
    the baseline then follows the size down (memory freed late lowers it), never up."""

    def __init__(self, budget_bytes: int, interval_s: float = 0.05) -> None:
        self.budget_bytes = budget_bytes
        self._interval_ns = int(interval_s * 1e9)
        self._next_ns = 0
        self.baseline = rss_bytes()
        #: How often the budget was exceeded.
        self.trips = 0

    def rebase(self) -> None:
        self.baseline = rss_bytes()

    def absorb(self, grown_bytes: int) -> None:
        """Count ``grown_bytes`` of growth as the process's own (a request's work), not a peer's: raise the baseline."""
        self.baseline += max(0, grown_bytes)

    def exceeded(self) -> bool:
        now = time.monotonic_ns()
        if now < self._next_ns:
            return False
        self._next_ns = now + self._interval_ns
        rss = rss_bytes()
        self.baseline = min(self.baseline, rss)
        grown = rss - self.baseline
        if grown <= self.budget_bytes:
            return False
        self.trips += 1
        log.warning("resident memory grew %d MiB past its baseline (budget %d MiB): a peer is holding an unfinished "
                    "message in ZeroMQ; resetting the sockets", grown >> 20, self.budget_bytes >> 20)
        return True
