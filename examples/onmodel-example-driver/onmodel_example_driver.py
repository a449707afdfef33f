"""Two third-party onmodel drivers: the face breathes (a device with a frame rate), and a UDP text controller that
sends only on change (an event-driven device).

They show the whole plugin API: class attributes for the name, description and channels; flags through
``add_arguments`` / ``from_args``; a ``_read`` hook that waits for the next frame. The host does the rest.
"""

from __future__ import annotations

import argparse
import logging
import math
import select
import socket
import time

from onmodel.drivers.base import Driver, DriverFrame

log = logging.getLogger(__name__)


class BreathingDriver(Driver):
    """Breath of ``period_s`` seconds: jawOpen and noseSneer* rise to ``depth`` and fall back, at ``fps``."""

    name = "breathing"
    description = "example plugin: a slow breathing motion (sine wave on jawOpen and the nostrils)"
    channels = ("jawOpen", "noseSneerLeft", "noseSneerRight")
    intent = "set"  # the values are meant exactly as generated: the manifold keeps them and completes the rest

    def __init__(self, period_s: float = 4.0, depth: float = 0.15, fps: float = 30.0) -> None:
        if period_s <= 0 or fps <= 0 or not 0 <= depth <= 1:
            raise ValueError("period and fps must be positive and depth in [0, 1]")
        self.period_s, self.depth, self.rate_hz = period_s, depth, fps

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("breathing")
        g.add_argument("--period", type=float, default=4.0, help="seconds per breath (default: 4)")
        g.add_argument("--depth", type=float, default=0.15, help="how far the jaw opens, 0..1 (default: 0.15)")
        g.add_argument("--fps", type=float, default=30.0, help="frames per second (default: 30)")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BreathingDriver:
        return cls(period_s=args.period, depth=args.depth, fps=args.fps)

    def _open(self) -> None:
        self._t0 = self._next = time.monotonic()

    def _read(self, timeout: float | None) -> DriverFrame | None:
        wait = self._next - time.monotonic()
        if timeout is not None and wait > timeout:
            time.sleep(timeout)
            return None  # idle: the host asks again
        time.sleep(max(0.0, wait))
        self._next += 1.0 / self.rate_hz
        phase = (time.monotonic() - self._t0) / self.period_s
        breath = self.depth * (1 - math.cos(2 * math.pi * phase)) / 2
        return DriverFrame(values={"jawOpen": breath, "noseSneerLeft": breath / 3, "noseSneerRight": breath / 3})


class UdpTextDriver(Driver):
    """An event-driven controller: UDP datagrams of ``name=value`` lines (``jawOpen=0.4``), sent only on change.

    It yields a frame per datagram and nothing while the controller is quiet (``rate_hz = None``); the host keeps
    the held values alive at the daemon meanwhile. A malformed line is logged and skipped: bad input never ends a
    driver.
    """

    name = "udp-text"
    description = "example plugin: event-driven, sets channels from 'name=value' lines sent over UDP on change"
    rate_hz = None  # event-driven: silent while the values hold
    intent = "set"  # a person sets the values with the controller: the manifold holds them

    def __init__(self, port: int = 9100, channels: tuple[str, ...] = ("jawOpen", "mouthSmileLeft", "mouthSmileRight",
                                                                       "eyeBlinkLeft", "eyeBlinkRight")) -> None:
        if not 0 < port < 65536:
            raise ValueError(f"port must be in 1..65535, got {port}")
        self.port, self.channels = port, tuple(channels)
        self._sock: socket.socket | None = None

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("udp-text")
        g.add_argument("--port", type=int, default=9100, help="UDP port on 127.0.0.1 to listen on (default: 9100)")
        g.add_argument("--channels", default="jawOpen,mouthSmileLeft,mouthSmileRight,eyeBlinkLeft,eyeBlinkRight",
                       help="the ARKit names it drives, comma-separated")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> UdpTextDriver:
        return cls(port=args.port, channels=tuple(c.strip() for c in args.channels.split(",") if c.strip()))

    def _open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("127.0.0.1", self.port))  # an OSError here is "device absent": the host retries
        except OSError:
            sock.close()
            raise
        self._sock = sock

    def _read(self, timeout: float | None) -> DriverFrame | None:
        assert self._sock is not None
        ready, _, _ = select.select([self._sock], [], [], timeout)
        if not ready:
            return None  # quiet: the values hold
        data = self._sock.recv(4096)
        values = {}
        for line in data.decode("utf-8", "replace").splitlines():
            name, sep, text = line.partition("=")
            try:
                value = float(text)
            except ValueError:
                value = math.nan
            if not sep or name.strip() not in self.channels or not math.isfinite(value):
                log.warning("udp-text: skipped %r (expected NAME=VALUE for one of %s)", line, ", ".join(self.channels))
                continue
            values[name.strip()] = min(max(value, 0.0), 1.0)
        return DriverFrame(values=values) if values else None

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
