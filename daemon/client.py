"""Talk to a running daemon's control channel (REQ/JSON, :mod:`onmodel.rpc`).

Light on purpose (pyzmq only): ``onmodel ctl``, ``onmodel up`` and tests use it. The corrected-frame output is read
with :class:`onmodel.subscriber.FrameSubscriber`.
"""

from __future__ import annotations

from typing import Any

import zmq

from onmodel import rpc
from onmodel.keys import ClientKeys
from onmodel.net import JsonRequester
from onmodel.paths import TCP_ONLY_WITH_FLAG


def no_reply_hint(endpoint: str) -> str:
    """What to check when the daemon at ``endpoint`` does not answer (for TCP: that it serves TCP only on request)."""
    if endpoint.startswith("tcp://"):
        return (f"is `onmodel daemon` running? Note: {TCP_ONLY_WITH_FLAG}; `onmodel ctl endpoints` lists what a "
                "running daemon serves")
    return "is `onmodel daemon` running?"


class ControlClient:
    """Requests to the daemon's control endpoint; a timed-out request resets the socket and raises
    :class:`~onmodel.errors.RequestTimeout`."""

    def __init__(self, endpoint: str, timeout_s: float = 2.0, context: zmq.Context | None = None,
                 curve: ClientKeys | None = None) -> None:
        """``curve``: keys for a daemon that serves its control socket with CURVE (on another host)."""
        self.endpoint = endpoint
        hint = no_reply_hint(endpoint) + (" Are our keys trusted there?" if curve is not None else "")
        self._req = JsonRequester(endpoint, timeout_s, context, curve.apply if curve is not None else None,
                                  peer="the daemon", hint=hint)

    def request(self, op: str, timeout_s: float | None = None, **fields: Any) -> dict[str, Any]:
        """Send ``{"op": op, **fields}`` and return the reply, ``ok`` true or false."""
        return self.send(rpc.request(op, **fields), timeout_s)

    def send(self, message: dict[str, Any], timeout_s: float | None = None) -> Any:
        """Send one request message as it is (``onmodel ctl send``) and return the decoded reply."""
        return self._req.request(message, timeout_s)

    def call(self, op: str, timeout_s: float | None = None, **fields: Any) -> dict[str, Any]:
        """As :meth:`request`, but a refusal raises :class:`~onmodel.errors.RequestError` with its code."""
        return rpc.check_reply(self.request(op, timeout_s, **fields))

    def close(self) -> None:
        self._req.close()

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
