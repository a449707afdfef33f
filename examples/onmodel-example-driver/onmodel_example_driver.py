"""A third-party onmodel driver: the face breathes (jaw and nostrils follow a slow sine wave).

It shows the whole plugin API: class attributes for the name, description and channels; flags through
``add_arguments`` / ``from_args``; a ``_read`` hook that waits for the next frame. The host does the rest.
"""

from __future__ import annotations

import argparse
import math
import time

from onmodel.drivers.base import Driver, DriverFrame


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
