"""Driver host overhead per frame: driver -> DriverFrame -> state -> RawFrame -> PUB send, against a bare PUB send of
the same bytes, in the same run, to the same real subscriber process over ipc (the daemon's default transport).

Frames are the bundled take's (52 channels per frame, like the webcam or replay) and one-channel frames (like a MIDI
fader). Prints µs per frame for each, the ratio, and where the host's time goes.

    python benchmarks/driver_host.py [--frames N]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import zmq  # noqa: E402

from onmodel.drivers import host as host_module  # noqa: E402
from onmodel.drivers.base import Driver, DriverFrame  # noqa: E402
from onmodel.drivers.host import Host, HostConfig  # noqa: E402
from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.schema import ARKIT_NAMES  # noqa: E402
from onmodel.takes import read_take  # noqa: E402

REPEATS = 3
SINK = """
import sys, zmq
ctx = zmq.Context(); s = ctx.socket(zmq.SUB); s.setsockopt(zmq.RCVHWM, 0); s.subscribe(b""); s.bind(sys.argv[1])
print("ready", flush=True)
n = 0
while True:
    msg = s.recv()
    if msg == b"stop":
        break
    n += 1
print(n, flush=True)
"""


class ListDriver(Driver):
    """Yields prepared frames as fast as it is asked, then ends."""

    name = "bench"

    def __init__(self, frames: list[DriverFrame], channels: tuple[str, ...]) -> None:
        self.frames, self.channels = frames, channels

    def _open(self) -> None:
        self._i = 0

    def _read(self, timeout: float | None) -> DriverFrame:
        if self._i >= len(self.frames):
            raise EOFError
        self._i += 1
        return self.frames[self._i - 1]


def _pub(ctx: zmq.Context, endpoint: str) -> zmq.Socket:
    """A PUB configured as the host configures its own."""
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, host_module.SEND_HWM)
    pub.setsockopt(zmq.XPUB_NODROP, 1)
    pub.setsockopt(zmq.IMMEDIATE, 1)
    pub.connect(endpoint)
    return pub


def _send_all(pub: zmq.Socket, messages: list[bytes]) -> tuple[float, int]:
    """Seconds to send ``messages`` (NOBLOCK, as the host does) and how many the full queue refused."""
    dropped = 0
    t0 = time.perf_counter()
    for data in messages:
        try:
            pub.send(data, zmq.NOBLOCK)
        except zmq.Again:
            dropped += 1
    return time.perf_counter() - t0, dropped


def _run_host(frames: list[DriverFrame], channels: tuple[str, ...], endpoint: str,
              ctx: zmq.Context) -> tuple[float, int]:
    """Seconds for a host to publish ``frames`` from a driver, and how many the full queue refused."""
    host = Host(ListDriver(frames, channels), HostConfig(endpoint, None, "bench"), context=ctx)
    t0 = time.perf_counter()
    host.run(threading.Event())
    return time.perf_counter() - t0, host.stats.frames_dropped


def _stage_costs(frames: list[DriverFrame], channels: tuple[str, ...], endpoint: str) -> dict[str, float]:
    """µs per frame of each host stage, each timed in its own loop."""
    host = Host(ListDriver(frames, channels), HostConfig(endpoint, None, "bench"))
    d = host.driver
    d.open()
    t0 = time.perf_counter()
    for _ in frames:
        d.read(0)
    t_read = time.perf_counter() - t0
    d.close()
    t0 = time.perf_counter()
    for f in frames:
        host._apply(f)
    t_apply = time.perf_counter() - t0
    t0 = time.perf_counter()
    for f in frames:
        host.encode(f)
    t_encode = time.perf_counter() - t0
    n = len(frames) / 1e6
    return {"driver read": t_read / n, "state update": t_apply / n, "RawFrame encode": t_encode / n}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20000)
    args = parser.parse_args()
    take = read_take(bundled_takes()[0]).weights
    rows = np.resize(take, (args.frames, take.shape[1]))
    cases = {
        "52-channel frames (webcam/replay)": (
            [DriverFrame(values=dict(zip(ARKIT_NAMES, r.tolist(), strict=True))) for r in rows], ARKIT_NAMES),
        "1-channel frames (MIDI fader)": (
            [DriverFrame(values={"jawOpen": float(v)}) for v in rows[:, ARKIT_NAMES.index("jawOpen")]],
            ("jawOpen",)),
    }
    # Flat out, both sides outrun the sink, and a refused send (queue full) costs less than a sent one, which would
    # flatter whichever side is refused more: an unbounded queue makes every send a real one, on both sides.
    host_module.SEND_HWM = 0
    with tempfile.TemporaryDirectory() as tmp:
        endpoint = f"ipc://{Path(tmp) / 'input'}"
        sink = subprocess.Popen([sys.executable, "-c", SINK, endpoint], stdout=subprocess.PIPE, text=True)
        assert sink.stdout is not None and sink.stdout.readline().strip() == "ready"
        ctx = zmq.Context()
        bare_pub = _pub(ctx, endpoint)
        time.sleep(0.5)  # connected and subscribed
        print(f"driver host overhead, {args.frames} frames per measurement, to a sink process over ipc "
              "(send queue unbounded on both sides)")
        for label, (frames, channels) in cases.items():
            # the bytes the host would send for these frames, for the bare baseline
            encoder = Host(ListDriver(frames, channels), HostConfig(endpoint, None, "bench"))
            messages = []
            for f in frames:
                encoder._apply(f)
                messages.append(encoder.encode(f))
            # best of three of each: the machine is shared, and the least disturbed run is the one to compare
            t_bare, dropped_bare = min(_send_all(bare_pub, messages) for _ in range(REPEATS))
            t_host, dropped_host = min(_run_host(frames, channels, endpoint, ctx) for _ in range(REPEATS))
            n = len(frames)
            bare_us, host_us = t_bare / n * 1e6, t_host / n * 1e6
            print(f"\n{label}")
            print(f"  bare PUB send of the same bytes : {bare_us:7.2f} µs/frame  (refused by a full queue: "
                  f"{dropped_bare})")
            print(f"  host, driver -> PUB send        : {host_us:7.2f} µs/frame  (refused: "
                  f"{dropped_host}; includes connect and teardown)")
            print(f"  ratio host / bare               : {host_us / bare_us:7.1f}x")
            print(f"  host overhead over the send     : {host_us - bare_us:7.2f} µs/frame "
                  f"(= {1e6 / max(host_us, 1e-9):,.0f} frames/s max)")
            stages = [_stage_costs(frames, channels, endpoint) for _ in range(REPEATS)]
            for stage in stages[0]:
                us = min(s[stage] for s in stages)
                print(f"    {stage:<16}: {us:6.2f} µs/frame")
        bare_pub.send(b"stop")
        received = sink.communicate(timeout=60)[0].strip()
        bare_pub.close(linger=1000)
        ctx.term()
        print(f"\nsink received {received} messages")


if __name__ == "__main__":
    main()
