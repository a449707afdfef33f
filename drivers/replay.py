"""Take replay: play a recorded Live Link Face or ARKit CSV as if it were a device, for demos, tests and benchmarks.

``onmodel drive replay TAKE [--rate R] [--loop] [--noise σ] [--dropout p] [--faults q] [--seed S]`` paces frames at
the take's frame rate times ``R`` (``--rate 0``: flat out), and can corrupt them like a noisy device: Gaussian noise of
standard deviation σ on every weight (clipped to [0, 1]), frames lost with probability p, and episodes of a tracker's
faults (conflicting channels, a region dropping out, spikes: :mod:`onmodel.drivers.faults`) starting with probability
q a frame. ``TAKE`` is a CSV file, or the
name of a take bundled with onmodel (``alex_rom_3``; ``--list-takes`` shows them), found from any directory. A Live
Link Face take's head and eye angle columns play as the frames' pose (:mod:`onmodel.livelink_pose`); a take without
them, or with them all zero, plays without a pose.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from onmodel.drivers.base import Driver, DriverFrame
from onmodel.drivers.faults import DeviceFaults
from onmodel.errors import ConfigError
from onmodel.livelink_pose import poses_from_take
from onmodel.paths import bundled_takes
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES
from onmodel.takes import read_take

#: Frame rate assumed for a take without a usable time column (Live Link Face records at 60 fps).
DEFAULT_FPS = 60.0


class ReplayDriver(Driver):
    """Plays ``weights`` (n_frames, 52) in ARKit order at ``fps * rate`` frames per second, with ``poses`` (one per
    frame) when given."""

    name = "replay"
    description = "play a recorded Live Link Face / ARKit CSV take at its frame rate, optionally noisy"
    channels = ARKIT_NAMES
    intent = "estimated"  # a capture: a tracker's estimate of a face, not values a person set

    def __init__(self, weights: np.ndarray, fps: float = DEFAULT_FPS, *, rate: float = 1.0, loop: bool = False,
                 noise: float = 0.0, dropout: float = 0.0, faults: float = 0.0, seed: int | None = None,
                 poses: list[Pose] | None = None) -> None:
        weights = np.asarray(weights, np.float32)
        if weights.ndim != 2 or weights.shape[1] != len(ARKIT_NAMES) or weights.shape[0] == 0:
            raise ValueError(f"weights must have shape (n_frames>0, {len(ARKIT_NAMES)}), got {weights.shape}")
        if poses is not None and len(poses) != weights.shape[0]:
            raise ValueError(f"{len(poses)} poses for {weights.shape[0]} frames")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if not rate >= 0:
            raise ValueError(f"rate must be >= 0 (0 = as fast as possible), got {rate}")
        if not noise >= 0:
            raise ValueError(f"noise sigma must be >= 0, got {noise}")
        if not 0 <= dropout < 1:
            raise ValueError(f"dropout must be a probability in [0, 1), got {dropout}")
        if not 0 <= faults <= 1:
            raise ValueError(f"faults must be a probability in [0, 1], got {faults}")
        self.weights, self.fps, self.rate, self.loop = weights, float(fps), float(rate), loop
        self.noise, self.dropout, self.faults, self.seed = float(noise), float(dropout), float(faults), seed
        self.poses = poses
        self.rate_hz = self.fps * self.rate if self.rate > 0 else None

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("replay")
        g.add_argument("take", metavar="TAKE", nargs="?",
                       help="a Live Link Face or ARKit CSV file, or the name of a bundled take (see --list-takes)")
        g.add_argument("--list-takes", action="store_true", help="list the bundled takes, then exit")
        g.add_argument("--rate", type=float, default=1.0,
                       help="speed factor over the take's frame rate; 0 plays as fast as possible (default: 1)")
        g.add_argument("--fps", type=float, default=None,
                       help=f"the take's frame rate when its time column is absent or wrong (default: from the "
                            f"timecodes, else {DEFAULT_FPS:g})")
        g.add_argument("--loop", action="store_true", help="start again at the end instead of stopping")
        g.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                       help="Gaussian noise with this standard deviation on every weight, clipped to [0, 1]")
        g.add_argument("--dropout", type=float, default=0.0, metavar="P",
                       help="probability that a frame is lost, like a flaky device (default: 0)")
        g.add_argument("--faults", type=float, default=0.0, metavar="Q",
                       help="probability a frame that a tracker's fault starts: conflicting channels, a region "
                            "dropping out, spikes, each lasting a few frames (default: 0)")
        g.add_argument("--seed", type=int, default=None, help="random seed for noise and dropout")

    @classmethod
    def run_tool(cls, args: argparse.Namespace) -> int | None:
        if not args.list_takes:
            return None
        for path in bundled_takes():
            print(f"{path.stem}  {path}")
        return 0

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ReplayDriver:
        if args.take is None:
            raise ConfigError("replay: name a take, a CSV file or a bundled take (see --list-takes)")
        take = read_take(args.take)  # a file or a bundled take's name; InputFormatError names the file, line and field
        try:
            return cls(take.weights, args.fps or take.fps or DEFAULT_FPS, rate=args.rate, loop=args.loop,
                       noise=args.noise, dropout=args.dropout, faults=args.faults, seed=args.seed,
                       poses=poses_from_take(take.angles))
        except ValueError as err:
            raise ConfigError(f"replay: {err}") from err

    # -- hooks ---------------------------------------------------------------------------------------------------

    def _open(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._faults = DeviceFaults(self.faults, self._rng)
        self._index = 0  # frames played (dropped ones included): frame i is due at _t0 + i / (fps * rate)
        self._t0 = time.monotonic()

    def _read(self, timeout: float | None) -> DriverFrame | None:
        while True:
            if self._index >= len(self.weights) and not self.loop:
                raise EOFError("end of take")
            if self.rate > 0:
                wait = self._t0 + self._index / (self.fps * self.rate) - time.monotonic()
                if wait > 0:
                    if timeout is not None and wait > timeout:
                        time.sleep(timeout)
                        return None
                    time.sleep(wait)
            at = self._index % len(self.weights)
            row = self.weights[at]
            self._index += 1
            if self.dropout and self._rng.random() < self.dropout:
                continue  # lost: its time slot passes without a frame
            if self.noise:
                row = np.clip(row + self._rng.normal(0.0, self.noise, row.shape), 0.0, 1.0)
            row = self._faults(row)
            return DriverFrame(values=dict(zip(ARKIT_NAMES, row.tolist(), strict=True)), t_capture_ns=time.time_ns(),
                               pose=self.poses[at] if self.poses is not None else None)
