"""The corrected-frame subscriber: a SUB socket on the daemon's output stream.

``next()`` returns every frame in order (a recorder, a test counting frames); ``latest()`` drains what is queued and
returns only the newest (a viewer: frames queued behind a slow render are skipped, never shown late). Both return
None when no frame came within their timeout: a quiet stream (no daemon yet, no driver) is a normal state for a
subscriber, unlike a request with no reply, which the request/reply clients raise ``RequestTimeout`` for. Malformed
messages are counted, logged and dropped. Light on purpose: pyzmq and the wire protocol only.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Protocol

import zmq

from onmodel.errors import ConfigError, ProtocolError
from onmodel.keys import ClientKeys
from onmodel.wire import MAX_MESSAGE_BYTES, CorrectedFrame

log = logging.getLogger(__name__)


class Counts(Protocol):
    """Where a subscriber counts (a caller's own statistics may be it, e.g. the viewer's)."""

    received: int
    malformed: int
    skipped: int


@dataclass
class SubscriberCounts:
    """Messages received, malformed ones dropped, and valid frames ``latest()`` skipped for a newer one."""

    received: int = 0
    malformed: int = 0
    skipped: int = 0


class FrameSubscriber:
    """SUB on ``endpoint`` (anything it accepts: ``ipc://``, ``tcp://``), subscribed to every frame.

    ``counts`` may be shared with a caller's own statistics (the viewer's); ``hwm`` bounds the queue; ``curve``
    holds the keys for a daemon on another host (its output is CURVE there).
    """

    def __init__(self, endpoint: str, context: zmq.Context | None = None, hwm: int = 1000,
                 counts: Counts | None = None, curve: ClientKeys | None = None) -> None:
        self.endpoint = endpoint
        self.counts: Counts = counts if counts is not None else SubscriberCounts()
        self._sock = (context or zmq.Context.instance()).socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVHWM, hwm)
        self._sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)  # anything bigger is not ours: the peer is cut
        self._sock.setsockopt(zmq.SUBSCRIBE, b"")
        if curve is not None:
            curve.apply(self._sock)
        try:
            self._sock.connect(endpoint)
        except zmq.ZMQError as err:
            self._sock.close()
            raise ConfigError(f"cannot connect to {endpoint!r}: {err}") from None

    @property
    def malformed(self) -> int:
        return self.counts.malformed

    def next(self, timeout_s: float | None = None) -> CorrectedFrame | None:
        """The next well-formed frame within ``timeout_s`` (None: wait forever); None when none came in time
        (never raises for a timeout)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if deadline is not None and not self._sock.poll(max(0, int((deadline - time.monotonic()) * 1000))):
                return None
            frame = self._decode(self._sock.recv())
            if frame is not None:
                return frame

    def latest(self, timeout_s: float) -> CorrectedFrame | None:
        """Wait up to ``timeout_s`` for a valid frame, then drain the queue and return the newest one."""
        deadline = time.monotonic() + timeout_s
        while True:
            newest = self._drain()
            if newest is not None:
                return newest
            left = deadline - time.monotonic()
            if left <= 0 or not self._sock.poll(max(1, int(left * 1000))):
                return None

    def _drain(self) -> CorrectedFrame | None:
        """Every message queued now; the newest valid frame among them (None when none was valid)."""
        newest: CorrectedFrame | None = None
        while True:
            try:
                data = self._sock.recv(zmq.NOBLOCK)
            except zmq.Again:
                return newest
            frame = self._decode(data)
            if frame is None:
                continue
            if newest is not None:
                self.counts.skipped += 1
            newest = frame

    def _decode(self, data: bytes) -> CorrectedFrame | None:
        self.counts.received += 1
        try:
            return CorrectedFrame.from_bytes(data)
        except ProtocolError as err:
            self.counts.malformed += 1
            log.warning("dropped a malformed frame from %s (%s): %s", self.endpoint, err.reason, err)
            return None

    def close(self) -> None:
        self._sock.close(linger=0)

    def __enter__(self) -> FrameSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
