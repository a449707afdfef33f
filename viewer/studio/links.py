"""The studio's links to the daemon and the refinement service, through the core alone (onmodel.net, onmodel.wire).

:class:`DaemonLink` publishes the page's sliders as raw frames of source ``studio`` into the daemon's input,
receives its corrected frames, and sends control requests; :class:`RefineLink` sends refinement requests. Requests
are blocking REQ/REP exchanges (:class:`onmodel.net.JsonRequester`), run in a worker thread one at a time, so the
event loop never waits on a socket. A service that does not answer is reported as :class:`ServiceDown`; ZeroMQ
reconnects by itself, so the next request after the service returns succeeds.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import numpy as np
import zmq
import zmq.asyncio

from onmodel.errors import OnmodelError, ProtocolError
from onmodel.net import JsonRequester
from onmodel.schema import N_CHANNELS
from onmodel.wire import MAX_MESSAGE_BYTES, CorrectedFrame, RawFrame

log = logging.getLogger(__name__)

#: The source id the page's sliders publish under.
SOURCE = "studio"


class ServiceDown(OnmodelError, ConnectionError):
    """A service did not answer within its timeout."""


class Refused(OnmodelError, ValueError):
    """A service answered with an error: ``code`` and ``field`` as it gave them."""

    def __init__(self, code: str, message: str, field: str | None = None) -> None:
        self.code, self.field = code, field
        super().__init__(message)


def _check_reply(reply: Any, who: str) -> dict[str, Any]:
    """The reply's fields, or Refused. Errors come as ``{"code", "message", "field"}`` or, from older services, a
    bare string."""
    if not isinstance(reply, dict):
        raise Refused("bad_reply", f"{who} sent a reply that is not a JSON object")
    if reply.get("ok"):
        return reply
    err = reply.get("error")
    if isinstance(err, dict):
        raise Refused(str(err.get("code", "refused")), str(err.get("message", "refused")), err.get("field"))
    raise Refused("refused", str(err or "refused without a reason"))


class Requests:
    """JSON requests to one REP endpoint, one at a time in a worker thread."""

    def __init__(self, endpoint: str, who: str, timeout_s: float, context: zmq.Context) -> None:
        self.endpoint, self.who = endpoint, who
        self._req = JsonRequester(endpoint, timeout_s, context)
        self._lock = asyncio.Lock()

    async def __call__(self, message: dict[str, Any], timeout_s: float | None = None) -> dict[str, Any]:
        async with self._lock:
            try:
                reply = await asyncio.to_thread(self._req.request, message, timeout_s)
            except ValueError as err:  # not JSON
                raise Refused("bad_reply", f"{self.who} sent a reply that is not JSON: {err}") from None
        if reply is None:
            raise ServiceDown(f"the {self.who} at {self.endpoint} did not answer (is it running?)")
        return _check_reply(reply, self.who)

    def close(self) -> None:
        self._req.close()


class DaemonLink:
    """The daemon's three sockets as the studio uses them: PUB into ``input``, SUB on ``output``, REQ ``control``."""

    def __init__(self, control: str, input: str, output: str, context: zmq.asyncio.Context) -> None:
        self.endpoints = {"control": control, "input": input, "output": output}
        self.control = Requests(control, "daemon", 1.0, zmq.Context.instance())
        self._pub = context.socket(zmq.PUB)
        self._pub.setsockopt(zmq.LINGER, 0)
        self._pub.connect(input)
        self._sub = context.socket(zmq.SUB)
        self._sub.setsockopt(zmq.LINGER, 0)
        self._sub.setsockopt(zmq.RCVHWM, 100)
        self._sub.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        self._sub.setsockopt(zmq.SUBSCRIBE, b"")
        self._sub.connect(output)
        self._seq = 0
        self.malformed = 0

    async def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        return await self.control({"cmd": cmd, **fields})

    def publish(self, weights: np.ndarray, mask: int) -> int:
        """Send the sliders as one raw frame; returns its capture time (ns), which the corrected frame carrying it
        repeats."""
        self._seq += 1
        t = time.time_ns()
        frame = RawFrame(SOURCE, self._seq, np.asarray(weights, np.float32).reshape(N_CHANNELS), mask, t)
        self._pub.send(frame.to_bytes(), zmq.NOBLOCK)
        return t

    async def latest_frame(self) -> CorrectedFrame:
        """Wait for a corrected frame and return the newest one queued (older ones are stale already)."""
        data = await self._sub.recv()
        while int(self._sub.getsockopt(zmq.EVENTS)) & zmq.POLLIN:
            data = await self._sub.recv()
        try:
            return CorrectedFrame.from_bytes(data)
        except ProtocolError as err:
            self.malformed += 1
            log.info("dropped a malformed corrected frame (%s)", err)
            return await self.latest_frame()

    def close(self) -> None:
        self.control.close()
        self._pub.close(linger=0)
        self._sub.close(linger=0)


class RefineLink:
    """Requests to the refinement service (docs/protocol.md, "Refinement service")."""

    def __init__(self, endpoint: str, timeout_s: float = 15.0) -> None:
        self.endpoint = endpoint
        self._requests = Requests(endpoint, "refinement service", timeout_s, zmq.Context.instance())

    async def request(self, op: str, timeout_s: float | None = None, **fields: Any) -> dict[str, Any]:
        return await self._requests({"op": op, **fields}, timeout_s)

    def close(self) -> None:
        self._requests.close()
