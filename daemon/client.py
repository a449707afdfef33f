"""Talk to a running daemon: the control channel (REQ/JSON) and the corrected-frame output (SUB).

Light on purpose (pyzmq and the wire protocol only): ``onmodel ctl``, ``onmodel up`` and tests use it.
"""

from __future__ import annotations

from typing import Any

import zmq

from onmodel.errors import DeviceError, ProtocolError
from onmodel.net import JsonRequester
from onmodel.wire import MAX_MESSAGE_BYTES, CorrectedFrame


class DaemonUnreachable(DeviceError):
    """No daemon answered on the control endpoint in time."""


class ControlClient:
    """Requests to the daemon's control endpoint (REQ/JSON); a timed-out request resets the socket."""

    def __init__(self, endpoint: str, timeout_s: float = 2.0, context: zmq.Context | None = None) -> None:
        self.endpoint = endpoint
        self._req = JsonRequester(endpoint, timeout_s, context)

    def request(self, cmd: str, timeout_s: float | None = None, **fields: Any) -> dict[str, Any]:
        """Send ``{"cmd": cmd, **fields}`` and return the reply. DaemonUnreachable on timeout."""
        reply: dict[str, Any] | None = self._req.request({"cmd": cmd, **fields}, timeout_s)
        if reply is None:
            timeout = self._req.timeout_s if timeout_s is None else timeout_s
            raise DaemonUnreachable(f"no reply from the daemon at {self.endpoint} within {timeout * 1000:.0f} ms "
                                    "(is `onmodel daemon` running?)")
        return reply

    def close(self) -> None:
        self._req.close()

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FrameSubscriber:
    """A SUB socket on the daemon's output; ``recv(timeout_s)`` returns the next CorrectedFrame or None."""

    def __init__(self, endpoint: str, context: zmq.Context | None = None, hwm: int = 1000) -> None:
        self._ctx = context or zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVHWM, hwm)
        self._sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        self._sock.setsockopt(zmq.SUBSCRIBE, b"")
        self._sock.connect(endpoint)
        self.malformed = 0

    def recv(self, timeout_s: float | None = None) -> CorrectedFrame | None:
        """The next well-formed frame within ``timeout_s`` (None: wait forever); malformed ones are counted."""
        while True:
            if timeout_s is not None and not self._sock.poll(int(timeout_s * 1000), zmq.POLLIN):
                return None
            data = self._sock.recv()
            try:
                return CorrectedFrame.from_bytes(data)
            except ProtocolError:
                self.malformed += 1

    def close(self) -> None:
        self._sock.close(linger=0)

    def __enter__(self) -> FrameSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
