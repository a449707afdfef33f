"""A bound on the memory ZeroMQ holds for peers, which no socket option gives.

libzmq keeps every part of a multipart message until its last part arrives, before the application can see any of
it, and ``ZMQ_MAXMSGSIZE`` bounds each part, not their number: one peer sending parts that never end grows the
process without limit (600 MiB in 3 s, measured on the daemon's input socket). Nothing of ours runs while that
happens, so the only bound there is from outside: watch the process's resident memory, and when it has grown past a
budget, drop the peer's connection (:mod:`onmodel.peers`; libzmq frees what it held) or, where that peer cannot be
named, close the sockets peers write to and bind them again; then hand the freed memory back to the system.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import threading
import time
from typing import Literal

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


#: What :meth:`MemoryGuard.check` found: within budget (or not checked yet), over budget as measured (freed memory
#: perhaps included), or still over budget once freed memory was handed back.
Verdict = Literal["ok", "over", "over_trimmed"]


class MemoryGuard:
    """Says when resident memory has grown more than ``budget_bytes`` over its baseline; checks at most every
    ``interval_s`` (a /proc read, a few microseconds). :meth:`rebase` takes the current size as the new baseline;
    the baseline then follows the size down (memory freed late lowers it), never up.

    Memory freed but still resident (peers' messages read and dropped) is not growth: the first check over budget
    hands freed memory back (``malloc_trim``, in a thread of its own: it takes milliseconds, which the caller's loop
    must not wait) and answers ``over``; a check after that trim, still over budget, answers ``over_trimmed``."""

    def __init__(self, budget_bytes: int, interval_s: float = 0.05) -> None:
        self.budget_bytes = budget_bytes
        self._interval_ns = int(interval_s * 1e9)
        self._next_ns = 0
        self._quiet_until_ns = 0
        self._trim: threading.Thread | None = None
        self.baseline = rss_bytes()
        #: How often the budget was exceeded (after a trim).
        self.trips = 0

    def rebase(self) -> None:
        self.baseline = rss_bytes()

    def absorb(self, grown_bytes: int) -> None:
        """Count ``grown_bytes`` of growth as the process's own (a request's work), not a peer's: raise the baseline."""
        self.baseline += max(0, grown_bytes)

    def exceeded(self) -> bool:
        """Over budget even with freed memory handed back."""
        return self.check() == "over_trimmed"

    def check(self) -> Verdict:
        now = time.monotonic_ns()
        if now < self._next_ns or now < self._quiet_until_ns:
            return "ok"
        self._next_ns = now + self._interval_ns
        grown = self._grown()
        if grown <= self.budget_bytes:
            self._trim = None
            return "ok"
        if self._trim is None or self._trim.is_alive():  # judged once the trim started over budget has finished
            if self._trim is None:
                self._start_trim()
            return "over"
        self._trim = None
        self.trips += 1
        log.warning("resident memory grew %d MiB past its baseline (budget %d MiB): a peer is holding an unfinished "
                    "message in ZeroMQ", grown >> 20, self.budget_bytes >> 20)
        return "over_trimmed"

    def settle(self, seconds: float) -> None:
        """Memory is being freed elsewhere (libzmq's I/O thread closing a connection): hand it back once freed, and
        report nothing for ``seconds``, so what is not back yet does not count again."""
        self._quiet_until_ns = time.monotonic_ns() + int(seconds * 1e9)
        self._start_trim(delay_s=seconds / 2)

    def _start_trim(self, delay_s: float = 0.0) -> None:
        def trim() -> None:
            time.sleep(delay_s)
            release_freed_memory()

        self._trim = threading.Thread(target=trim, name="onmodel-trim", daemon=True)
        self._trim.start()

    def _grown(self) -> int:
        rss = rss_bytes()
        self.baseline = min(self.baseline, rss)
        return rss - self.baseline
