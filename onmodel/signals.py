"""Signals for every long-running onmodel command: SIGTERM/SIGINT set a stop event, SIGHUP (optionally) a reload
event; the handlers do nothing else, and the previous handlers come back when the block ends."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def signals_to(stop: threading.Event, reload: threading.Event | None = None) -> Iterator[None]:
    """Route SIGTERM/SIGINT to ``stop`` (and SIGHUP to ``reload``) inside the block.

    Off the main thread (where Python cannot install handlers, e.g. a caller running the loop in a thread) it does
    nothing: the caller owns ``stop`` there.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    wanted = {signal.SIGTERM: stop, signal.SIGINT: stop}
    if reload is not None:
        wanted[signal.SIGHUP] = reload
    previous = {sig: signal.signal(sig, lambda *_, e=event: e.set()) for sig, event in wanted.items()}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
