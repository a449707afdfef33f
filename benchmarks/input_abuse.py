"""Frames a 60 Hz source loses end to end while another peer abuses the daemon's input socket, against the same
source and subscriber with no abuser, in the same run.

Real processes on ipc sockets in a private folder: ``onmodel daemon`` (bundled model, no OSC), a source publishing one
raw frame every 1/60 s, a subscriber recording which capture times came out corrected, and an abuser sending multipart
messages of ``--message-mib`` (80 MiB: parts of 60,000 bytes, each under the 64 KiB part limit) at up to ``--mbps``
(300 MB/s) for the abuse phase, and never more than ``--max-gib`` in all. A source frame is lost when no corrected
frame carries its capture time (dropped, or superseded by the next one in the same tick).

    python benchmarks/input_abuse.py [--seconds S] [--mbps R] [--message-mib M] [--json]

Prints, for the baseline and the abused run: frames sent, frames lost (count and %), gaps over 100 ms in the output and
the longest, the bytes the abuser offered, and the daemon's ``peers_dropped``, ``peers_refused`` and
``socket_resets``; then what the abuse cost: the abused loss less the baseline's (what a loaded machine loses anyway),
in points. The target is at most 5. ``--json`` adds one JSON line of both results.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

RATE_HZ = 60.0
PART_BYTES = 60_000
#: Time for the daemon, the source and the subscriber to connect before anything is counted.
SETTLE_S = 1.5


def source(endpoint: str, seconds: float, log: str) -> None:
    """One raw frame every 1/60 s; writes the capture times it sent, one per line."""
    import numpy as np
    import zmq

    from onmodel.wire import RawFrame

    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 64)  # what the driver host queues
    pub.connect(endpoint)
    time.sleep(SETTLE_S)
    face = np.full(52, 0.3, np.float32)
    sent = []
    start = time.monotonic()
    for seq in range(int(seconds * RATE_HZ)):
        time.sleep(max(0.0, start + seq / RATE_HZ - time.monotonic()))
        t = time.time_ns()
        pub.send(RawFrame(source="bench", seq=seq, weights=face, t_capture_ns=t).to_bytes())
        sent.append(t)
    Path(log).write_text("\n".join(map(str, sent)))
    pub.close(linger=0)
    ctx.term()


def subscribe(endpoint: str, seconds: float, log: str) -> None:
    """Capture times of the corrected frames that came out, with their arrival times, until ``seconds`` pass."""
    import zmq

    from onmodel.wire import CorrectedFrame

    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.subscribe(b"")
    sub.connect(endpoint)
    got = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if sub.poll(50):
            frame = CorrectedFrame.from_bytes(sub.recv())
            got.append(f"{frame.t_capture_ns} {time.monotonic_ns()}")
    Path(log).write_text("\n".join(got))
    sub.close(linger=0)
    ctx.term()


def abuse(endpoint: str, seconds: float, mbps: float, message_mib: float, max_bytes: int, log: str) -> None:
    """Multipart messages of ``message_mib`` at up to ``mbps`` MB/s for ``seconds``, ``max_bytes`` at most."""
    import zmq

    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 2)  # the abuser's own memory stays small; ZeroMQ reconnects it when dropped
    pub.connect(endpoint)
    part = zmq.Frame(b"x" * PART_BYTES)
    parts = [part] * max(1, int(message_mib * (1 << 20)) // PART_BYTES)
    size = len(parts) * PART_BYTES
    sent = 0
    start = time.monotonic()
    while time.monotonic() - start < seconds and sent + size <= max_bytes:
        pub.send_multipart(parts, copy=False)
        sent += size
        time.sleep(max(0.0, start + sent / (mbps * 1e6) - time.monotonic()))
    Path(log).write_text(str(sent))
    pub.close(linger=0)
    ctx.term()


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, __file__, *args])


def run(tmp: Path, seconds: float, mbps: float, message_mib: float, max_bytes: int) -> dict[str, float]:
    """One case (``mbps`` 0: no abuser): the source's frames lost, output gaps, the daemon's counters."""
    from onmodel.daemon.client import ControlClient

    inp, out, ctl = (f"ipc://{tmp}/ab-{n}" for n in ("in", "out", "ctl"))
    daemon = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "daemon", "--input", inp, "--output", out,
                               "--control", ctl, "--no-osc", "--log-level", "error"])
    procs = []
    try:
        with ControlClient(ctl, timeout_s=5.0) as c:
            deadline = time.monotonic() + 60
            while True:  # serving: answers ping
                try:
                    c.request("ping", timeout_s=1.0)
                    break
                except Exception:
                    if time.monotonic() > deadline or daemon.poll() is not None:
                        raise
            procs.append(_spawn("--role", "subscribe", out, str(seconds + 2 * SETTLE_S + 1), str(tmp / "got")))
            procs.append(_spawn("--role", "source", inp, str(seconds), str(tmp / "sent")))
            if mbps > 0:
                procs.append(_spawn("--role", "abuse", inp, str(seconds + SETTLE_S), str(mbps), str(message_mib),
                                    str(max_bytes), str(tmp / "abused")))
            for p in procs:
                p.wait(timeout=seconds + 120)
            stats = c.request("stats")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        daemon.terminate()
        daemon.wait(timeout=30)
    sent = [int(t) for t in (tmp / "sent").read_text().split()]
    got = [tuple(map(int, line.split())) for line in (tmp / "got").read_text().splitlines()]
    ours = set(sent)
    arrived = sorted(at for t, at in got if t in ours)  # not the frames easing to neutral once the source stops
    gaps = [(b - a) / 1e6 for a, b in zip(arrived, arrived[1:], strict=False)]
    lost = len(ours - {t for t, _ in got})
    return {"sent": len(sent), "lost": lost, "lost_pct": 100.0 * lost / max(1, len(sent)),
            "gaps_over_100ms": sum(g > 100 for g in gaps), "longest_gap_ms": max(gaps, default=0.0),
            "abuser_bytes": int((tmp / "abused").read_text()) if mbps > 0 else 0,
            "peers_dropped": stats.get("peers_dropped", 0), "peers_refused": stats.get("peers_refused", 0),
            "socket_resets": stats["socket_resets"],
            "multipart_dropped": stats["drops"].get("multipart", 0), "drops": stats["drops"],
            "frames_in": stats["frames_in"], "frames_out": stats["frames_out"]}


def _row(name: str, r: dict[str, float]) -> str:
    return (f"{name:<9} sent {r['sent']:>5}  lost {r['lost']:>4} ({r['lost_pct']:5.1f} %)  gaps>100ms "
            f"{r['gaps_over_100ms']:>3}  longest {r['longest_gap_ms']:6.1f} ms  abuser offered "
            f"{r['abuser_bytes'] / 1e9:5.2f} GB  peers dropped {r['peers_dropped']:>3}, refused "
            f"{r['peers_refused']:>3}  socket_resets {r['socket_resets']:>3}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--role", choices=("source", "subscribe", "abuse"), help=argparse.SUPPRESS)
    p.add_argument("args", nargs="*", help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, default=20.0, help="length of each case (default 20)")
    p.add_argument("--mbps", type=float, default=300.0, help="the abuser's rate cap, MB/s (default 300)")
    p.add_argument("--message-mib", type=float, default=80.0, help="the abuser's message size (default 80 MiB)")
    p.add_argument("--max-gib", type=float, default=8.0, help="the most the abuser sends (default 8 GiB)")
    p.add_argument("--json", action="store_true", help="also print both results as one JSON line")
    a = p.parse_args()
    if a.role == "source":
        source(a.args[0], float(a.args[1]), a.args[2])
    elif a.role == "subscribe":
        subscribe(a.args[0], float(a.args[1]), a.args[2])
    elif a.role == "abuse":
        abuse(a.args[0], float(a.args[1]), float(a.args[2]), float(a.args[3]), int(a.args[4]), a.args[5])
    else:
        results = {}
        for name, mbps in (("baseline", 0.0), ("abused", a.mbps)):
            with tempfile.TemporaryDirectory(prefix="onmodel-abuse-") as tmp:
                results[name] = run(Path(tmp), a.seconds, mbps, a.message_mib, int(a.max_gib * (1 << 30)))
            print(_row(name, results[name]), flush=True)
        base, hit = results["baseline"]["lost_pct"], results["abused"]["lost_pct"]
        print(f"frames the abuse cost the source: {hit - base:+.1f} points ({hit:.1f} % lost under abuse, "
              f"{base:.1f} % without; target <= 5)")
        if a.json:
            print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
