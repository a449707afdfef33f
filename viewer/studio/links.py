"""The studio's links to the daemon and the refinement service, through the core alone (``onmodel.rpc``,
``onmodel.net``, ``onmodel.subscriber``, ``onmodel.wire``).

:class:`DaemonLink` publishes the page's sliders as raw frames of source ``studio`` into the daemon's input,
receives its corrected frames (the newest only: frames queued behind a busy moment are stale), and sends control
requests; :class:`RefineLink` sends refinement requests. Requests are the core's blocking REQ/REP exchanges, run in a
worker thread one at a time, so the event loop never waits on a socket. A service that does not answer raises
:class:`onmodel.errors.RequestTimeout`, a refusal :class:`onmodel.errors.RequestError` with the service's code;
ZeroMQ reconnects by itself, so the first request after a service returns succeeds.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import numpy as np
import zmq

from onmodel import rpc
from onmodel.net import JsonRequester
from onmodel.schema import N_CHANNELS
from onmodel.subscriber import FrameSubscriber
from onmodel.wire import CorrectedFrame, RawFrame

log = logging.getLogger(__name__)

#: The source id the page's sliders publish under.
SOURCE = "studio"
#: How long one wait for a corrected frame lasts before the frame loop looks again (it is cancelled between waits).
FRAME_WAIT_S = 0.25


class Requests:
    """Requests to one REP endpoint, one at a time in a worker thread."""

    def __init__(self, endpoint: str, peer: str, hint: str, timeout_s: float) -> None:
        self._req = JsonRequester(endpoint, timeout_s, peer=peer, hint=hint)
        self._lock = asyncio.Lock()

    async def __call__(self, op: str, fields: dict[str, Any], timeout_s: float | None = None) -> dict[str, Any]:
        """The reply's fields; RequestTimeout or RequestError as the core's clients raise them."""
        async with self._lock:
            exchange = asyncio.ensure_future(asyncio.to_thread(self._req.request, rpc.request(op, **fields),
                                                               timeout_s))
            try:
                reply = await asyncio.shield(exchange)
            except asyncio.CancelledError:  # the socket is free for the next request only once this exchange ended
                await asyncio.wait([exchange])
                if not exchange.cancelled():
                    exchange.exception()  # its answer is unread, its failure too: neither is logged as lost
                raise
        return rpc.check_reply(reply)

    def close(self) -> None:
        self._req.close()


class DaemonLink:
    """The daemon's three sockets as the studio uses them: PUB into ``input``, SUB on ``output``, REQ ``control``."""

    def __init__(self, control: str, input: str, output: str) -> None:
        self.endpoints = {"control": control, "input": input, "output": output}
        self._control = Requests(control, "the daemon", "is `onmodel daemon` running?", 1.0)
        self._pub: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.PUB)
        self._pub.setsockopt(zmq.LINGER, 0)
        self._pub.connect(input)
        self._sub = FrameSubscriber(output, hwm=100)
        self._seq = 0

    async def request(self, op: str, **fields: Any) -> dict[str, Any]:
        return await self._control(op, fields)

    def publish(self, weights: np.ndarray, mask: int, set_mask: int = 0) -> int:
        """Send the sliders as one raw frame (``set_mask``: the channels a person holds); returns its capture time
        (ns), which the corrected frame carrying it repeats. Never blocks: with no daemon connected the frame is
        dropped, as a device's would be."""
        self._seq += 1
        t = time.time_ns()
        frame = RawFrame(SOURCE, self._seq, np.asarray(weights, np.float32).reshape(N_CHANNELS), mask, t,
                         set_mask=set_mask & mask)
        try:
            self._pub.send(frame.to_bytes(), zmq.NOBLOCK)
        except zmq.Again:
            pass
        return t

    async def latest_frame(self) -> CorrectedFrame:
        """Wait for a corrected frame; the newest one queued."""
        while True:
            frame = await asyncio.to_thread(self._sub.latest, FRAME_WAIT_S)
            if frame is not None:
                return frame

    def close(self) -> None:
        self._control.close()
        self._pub.close(linger=0)
        self._sub.close()


class RefineLink:
    """Requests to the refinement service (docs/protocol.md, "Refinement service")."""

    def __init__(self, endpoint: str, timeout_s: float = 15.0) -> None:
        self.endpoint = endpoint
        self._requests = Requests(endpoint, "the refinement service", "is `onmodel refine serve` running?", timeout_s)

    async def request(self, op: str, timeout_s: float | None = None, **fields: Any) -> dict[str, Any]:
        return await self._requests(op, fields, timeout_s)

    def close(self) -> None:
        self._requests.close()
