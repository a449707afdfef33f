"""The daemon's output rate and queueing delay under overload, against one source at 60 Hz in the same run.

Real processes on ipc sockets: ``onmodel daemon`` (bundled model, no OSC) and publishers from daemon_latency.py.
The output rate is counted from the daemon's ``frames_out`` over 0.25 s windows; the delay is its end-to-end latency
(capture at the publisher to send), which under overload is mostly time spent queued in ZeroMQ.

    python benchmarks/daemon_overload.py [--seconds S]

Cases: 1 source at 60 Hz (the baseline: one frame out per frame in), 4 sources flat out (about 10x what the daemon
can take) with the default ``input_hwm`` (1000), and the same with ``input_hwm = 100``. Each publisher queues 64
frames, as the driver host does: what a frame waits is both queues together.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

LATENCY = Path(__file__).with_name("daemon_latency.py")
#: What the driver host queues per driver (drivers/host.py): the publishers here queue the same.
SEND_HWM = 64


def run(tmp: Path, sources: int, rate: float, seconds: float, hwm: int) -> dict[str, float]:
    """One case: ``sources`` publishers at ``rate`` (0: flat out), each queueing what a driver host does."""
    from onmodel.daemon.client import ControlClient

    inp, out, ctl = (f"ipc://{tmp}/ov-{n}" for n in ("in", "out", "ctl"))
    config = tmp / "overload.toml"
    config.write_text(f"[endpoints]\ninput_hwm = {hwm}\n")
    daemon = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "daemon", "--config", str(config), "--input",
                               inp, "--output", out, "--control", ctl, "--no-osc", "--log-level", "warning"])
    time.sleep(1.5)
    pubs = [subprocess.Popen([sys.executable, str(LATENCY), "--role", "publish", inp, str(rate), "100000000",
                              f"src{i}", str(SEND_HWM)]) for i in range(sources)]
    counts, stamps = [], []
    try:
        with ControlClient(ctl, timeout_s=5.0) as c:
            time.sleep(1.5)
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                s = c.request("stats")
                counts.append(s["frames_out"])
                stamps.append(s["uptime_s"])
                time.sleep(0.25)
            last = c.request("stats")
    finally:
        for p in pubs:
            p.terminate()
            p.wait()
        daemon.terminate()
        daemon.wait()
    rates = np.diff(counts) / np.diff(stamps)
    lat = last["latency_end_to_end"]
    return {"min": float(rates.min()), "median": float(np.median(rates)), "max": float(rates.max()),
            "in": float(last["rate_in_hz"]), "p50_ms": lat["p50_us"] / 1e3, "p99_ms": lat["p99_us"] / 1e3}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=4.0, help="seconds sampled per case (default: 4)")
    a = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="omov", dir="/tmp"))
    print(f"{'case':<28} {'in/s':>9} {'out/s min':>10} {'median':>8} {'max':>8} {'max/min':>8} "
          f"{'e2e p50':>9} {'e2e p99':>9}")
    base = None
    for label, sources, rate, hwm in (("1 source, 60 Hz", 1, 60.0, 1000), ("4 flat out, input_hwm 1000", 4, 0.0, 1000),
                                      ("4 flat out, input_hwm 100", 4, 0.0, 100)):
        r = run(tmp, sources, rate, a.seconds, hwm)
        base = base or r
        print(f"{label:<28} {r['in']:>9,.0f} {r['min']:>10,.0f} {r['median']:>8,.0f} {r['max']:>8,.0f} "
              f"{r['max'] / max(r['min'], 1e-9):>7.2f}x {r['p50_ms']:>7.1f}ms {r['p99_ms']:>7.1f}ms"
              f"   (median out {r['median'] / base['median']:.1f}x the baseline's)", flush=True)
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
