"""End-to-end latency driver -> daemon -> subscriber, against the bare pyzmq two-hop floor measured in the same run.

Three real processes each way, on ipc sockets:

* floor:  publisher -> forwarder (SUB recv, PUB send, no work) -> this process (SUB)
* daemon: publisher -> ``onmodel daemon`` (bundled model, VMC output on) -> this process (SUB)

at 60 Hz, 1 kHz and flat out, the daemon with its default settings and, at 60 Hz and 1 kHz, also with
``--no-prewarm`` (no rehearsal of the frame path before a steady input's next frame), each against the floor measured
just before it. The publisher is an estimated source (version-3 frames, no channel set), as the webcam and replay
drivers are. Latency is receive time minus the publisher's capture time (one clock: one machine). "cpu/frame" is the
server's CPU time (all its threads, from /proc) per frame received, over the first 90 % of the frames. Then throughput
with several sources publishing flat out at once, from the daemon's own stats.

    python benchmarks/daemon_latency.py [--quick]

Targets: added latency over the floor <= 300 us median at 60 Hz; p99 <= 1 ms at 1 kHz. "in daemon" is the daemon's
own receipt-to-send time (t_out - t_in from its stats). Flat out, the floor forwards and queues every frame while the
daemon keeps only the newest per source (latest wins), so there the ratio measures queueing, not work. With the
rehearsal on, the added latency at 60 Hz can be below the daemon's own work, even negative: the daemon naps on its
input just before the frame is due and wakes for it sooner than the floor's forwarder, asleep in a receive since
the frame before (docs/protocol.md, "Prewarm").
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zmq

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")


#: The bundled take whose natural faces the "take" cases publish.
TAKE = "alex_rom_3"
#: The publisher's set mask: an estimated source, as the webcam and the replay drivers are (none of its channels set).
SET_MASK = 0


def publish(endpoint: str, rate: float, count: int, source: str, hwm: int = 100_000, faces: str = "random") -> None:
    """Role: a driver. Connects, waits for the subscription to settle, publishes ``count`` frames at ``rate``,
    queueing up to ``hwm`` of them (the floor must never drop one; a real driver host queues 64). ``faces``:
    ``random`` (uniform: beyond the model's far distance, its costliest correction) or a bundled take's name (natural
    faces, as a replay sends)."""
    from onmodel.takes import read_take
    from onmodel.wire import RawFrame

    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, hwm)
    pub.connect(endpoint)
    time.sleep(0.5)
    rng = np.random.default_rng(0)
    frames = rng.random((256, 52)).astype(np.float32) if faces == "random" else read_take(faces).weights
    period = 1.0 / rate if rate > 0 else 0.0
    next_t = time.perf_counter()
    for seq in range(count):
        pub.send(RawFrame(source=source, seq=seq, weights=frames[seq % len(frames)], t_capture_ns=time.time_ns(),
                          set_mask=SET_MASK).to_bytes())
        if period:
            next_t += period
            while (delay := next_t - time.perf_counter()) > 0:
                if delay > 0.002:
                    time.sleep(delay - 0.001)  # sleep most of the wait, spin the last millisecond for accuracy
    time.sleep(0.5)
    pub.close()
    ctx.term()


def forward(inp: str, out: str) -> None:
    """Role: the floor. recv on a bound SUB, send on a bound PUB, no work at all."""
    ctx = zmq.Context()
    sub, pub = ctx.socket(zmq.SUB), ctx.socket(zmq.PUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.bind(inp)
    pub.bind(out)
    while True:
        pub.send(sub.recv())


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, __file__, *args])


#: How long a publisher may take to start and send its first frame.
START_S = 60.0


def _collect(sub: zmq.Socket, expect: int, t_offset: int, timeout_s: float, pid: int) -> tuple[np.ndarray, float]:
    """Latencies (us) of the frames received until ``expect`` arrived or the stream went quiet for ``timeout_s``, and
    the CPU time (us) process ``pid`` spent per frame from the first frame received to the 90 % mark of ``expect``
    (NaN when fewer came: flat out, where the daemon keeps only the newest).
    A corrected frame the daemon sent with no input (a stale source easing out: capture time = its receipt time)
    carries no publisher's frame and is skipped."""
    lat: list[float] = []
    cpu, last = [0, 0], max(2, expect * 9 // 10)
    # the first frame may take a loaded machine's publisher start-up; after it, a quiet spell ends the stream
    while len(lat) < expect and sub.poll(int((timeout_s if lat else START_S) * 1000)):
        data = sub.recv()
        t = time.time_ns()
        captured = int.from_bytes(data[t_offset:t_offset + 8], "little")
        if len(data) >= 80 and data[5] == 2 and captured == int.from_bytes(data[72:80], "little"):
            continue
        lat.append((t - captured) / 1e3)
        if len(lat) in (1, last):  # read after the frame's time was taken: the reading is not in its latency
            cpu[len(lat) > 1] = _cpu_ns(pid)
    per_frame = (cpu[1] - cpu[0]) / 1e3 / (last - 1) if cpu[1] else float("nan")
    return np.array(lat), per_frame


def _wait_until_forwarding(inp: str, sub: zmq.Socket, timeout_s: float = 120.0) -> None:
    """Probe frames into ``inp`` until one comes out on ``sub`` (the server is up, however long a loaded machine
    took to start it), then wait until the output is quiet again (the daemon eases the probe out)."""
    from onmodel.wire import RawFrame

    probe: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.PUB)
    probe.connect(inp)
    deadline = time.monotonic() + timeout_s
    seq = 0
    while not sub.poll(50):
        if time.monotonic() > deadline:
            raise RuntimeError(f"nothing came out of the server within {timeout_s:g} s")
        probe.send(RawFrame(source="bench", seq=seq, weights=np.zeros(52, np.float32)).to_bytes())
        seq += 1
    probe.close(linger=0)
    while sub.poll(1500):  # longer than the daemon's stale timeout plus its ease
        sub.recv()


def _cpu_ns(pid: int) -> int:
    """CPU time so far of every thread of process ``pid`` (nanoseconds, from /proc/PID/task/*/schedstat)."""
    total = 0
    for stat in Path(f"/proc/{pid}/task").glob("*/schedstat"):
        try:
            total += int(stat.read_text().split()[0])
        except (OSError, IndexError, ValueError):  # a thread that ended meanwhile
            continue
    return total


def run_case(kind: str, rate: float, count: int, tmp: Path, model: str | None,
             flags: tuple[str, ...] = (), faces: str = "random") -> dict[str, Any]:
    inp, out, ctl = (f"ipc://{tmp}/{kind}-{n}" for n in ("in", "out", "ctl"))
    if kind == "floor":
        server = _spawn("--role", "forward", inp, out)
    else:
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a VMC receiver that never reads: the send is real
        udp.bind(("127.0.0.1", 0))
        cmd = [sys.executable, "-m", "onmodel.cli", "daemon", "--input-endpoint", inp, "--output-endpoint", out,
               "--control-endpoint", ctl,
               "--osc", f"127.0.0.1:{udp.getsockname()[1]}", "-q", *flags]
        server = subprocess.Popen(cmd + (["--model", model] if model else []))
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVHWM, 100_000)
    sub.connect(out)
    _wait_until_forwarding(inp, sub)
    pub = _spawn("--role", "publish", inp, str(rate), str(count), "bench", "--faces", faces)
    # the floor forwards raw frames (t_capture at byte 48); corrected frames carry it at the same offset
    lat, cpu_us = _collect(sub, count, 48, timeout_s=3.0, pid=server.pid)
    pub.wait()
    stats = _daemon_stats(ctl) if kind == "daemon" else {}
    server.terminate()
    server.wait()
    sub.close()
    inside = stats.get("latency_processing", {})
    return {"n": lat.size, "p50": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
            "dropped": count - lat.size, "superseded": stats.get("drops", {}).get("superseded", 0),
            "inside": f"{inside.get('p50_us', float('nan')):.0f}/{inside.get('p99_us', float('nan')):.0f}us",
            "cpu_us": cpu_us, "prewarmed": stats.get("prewarmed", 0)}


def _daemon_stats(ctl: str) -> dict:
    from onmodel.daemon.client import ControlClient

    with ControlClient(ctl, timeout_s=3.0) as c:
        return c.request("stats")


def throughput(n_sources: int, seconds: float, tmp: Path, model: str | None) -> tuple[float, float]:
    """Frames/s the daemon takes in and sends out with ``n_sources`` publishing flat out."""
    from onmodel.daemon.client import ControlClient

    inp, out, ctl = (f"ipc://{tmp}/tp-{n}" for n in ("in", "out", "ctl"))
    cmd = [sys.executable, "-m", "onmodel.cli", "daemon", "--input-endpoint", inp, "--output-endpoint", out,
           "--control-endpoint", ctl, "--no-osc", "-q"] + (["--model", model] if model else [])
    daemon = subprocess.Popen(cmd)
    time.sleep(1.5)
    pubs = [_spawn("--role", "publish", inp, "0", "100000000", f"src{i}") for i in range(n_sources)]
    with ControlClient(ctl, timeout_s=5.0) as c:
        time.sleep(1.5)
        a = c.request("stats")
        time.sleep(seconds)
        b = c.request("stats")
    for p in pubs:
        p.terminate()
        p.wait()
    daemon.terminate()
    daemon.wait()
    dt = b["uptime_s"] - a["uptime_s"]
    return (b["frames_in"] - a["frames_in"]) / dt, (b["frames_out"] - a["frames_out"]) / dt


def start_to_serving(tmp: Path, model: str | None, runs: int = 3) -> list[float]:
    """Seconds from spawning ``onmodel daemon`` to its first control reply (what a systemd restart costs, plus
    RestartSec), each start binding over the socket files the previous one left."""
    from onmodel.daemon.client import ControlClient
    from onmodel.errors import RequestTimeout

    inp, out, ctl = (f"ipc://{tmp}/st-{n}" for n in ("in", "out", "ctl"))
    cmd = [sys.executable, "-m", "onmodel.cli", "daemon", "--input-endpoint", inp, "--output-endpoint", out,
           "--control-endpoint", ctl, "--no-osc", "-q"] + (["--model", model] if model else [])
    times = []
    for _ in range(runs):
        t0 = time.monotonic()
        daemon = subprocess.Popen(cmd)
        with ControlClient(ctl) as c:
            while True:
                try:
                    c.request("ping", timeout_s=0.05)
                    break
                except RequestTimeout:
                    continue
        times.append(time.monotonic() - t0)
        daemon.kill()  # like a crash: stale ipc files stay behind for the next start
        daemon.wait()
    return times


def stage_costs(model: str | None, n: int = 5000) -> dict[str, float]:
    """Median microseconds of each step of the daemon's per-frame work, run back to back in this process (warm)."""
    from onmodel.daemon.config import DaemonConfig, OscTarget
    from onmodel.daemon.filter import FrameFilter
    from onmodel.daemon.merge import Merger
    from onmodel.daemon.osc_out import OscSender
    from onmodel.projector.manifold import Manifold
    from onmodel.wire import RawFrame, encode_corrected

    c = DaemonConfig()
    x = np.random.default_rng(0).random(52).astype(np.float32)
    data = RawFrame("bench", 1, x, set_mask=SET_MASK).to_bytes()
    merger, flt = Merger(c.merge), FrameFilter(Manifold.load(model), c.filter, c.smoothing)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    osc = OscSender([OscTarget("127.0.0.1", udp.getsockname()[1])], 2)
    now = time.time_ns()
    out = flt(x, 0.0)
    steps = {
        "decode": lambda: RawFrame.from_bytes(data),
        "merge": lambda: (merger.update("bench", x, (1 << 52) - 1, 1, now), merger.merged(now)),
        "project": lambda: flt(x, 1.0, SET_MASK),
        "encode": lambda: encode_corrected("face", 1, out.raw, out.corrected, out.distance_raw,
                                          out.distance_corrected, out.mode, out.alpha, 1, now, now, now),
        "osc (encode + 2 sendto)": lambda: osc.send(out.corrected, out.distance_raw, out.distance_corrected),
    }
    costs = {}
    for name, fn in steps.items():
        ts = np.empty(n)
        for i in range(n):
            t = time.perf_counter_ns()
            fn()
            ts[i] = time.perf_counter_ns() - t
        costs[name] = float(np.median(ts) / 1e3)
    osc.close()
    udp.close()
    return costs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--role", choices=("publish", "forward"))
    p.add_argument("args", nargs="*")
    p.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    p.add_argument("--model", help="model bundle (default: the bundled model)")
    p.add_argument("--faces", default="random", help=argparse.SUPPRESS)  # the publisher role's faces
    a = p.parse_args()
    if a.role == "publish":
        hwm = int(a.args[4]) if len(a.args) > 4 else 100_000
        return publish(a.args[0], float(a.args[1]), int(a.args[2]), a.args[3], hwm, a.faces)
    if a.role == "forward":
        return forward(a.args[0], a.args[1])
    scale = 0.2 if a.quick else 1.0
    off = ("--no-prewarm",)
    n60, n1k = int(600 * scale), int(5000 * scale)
    cases = [("60 Hz", 60.0, n60, (), "random"), ("60 Hz off", 60.0, n60, off, "random"),
             ("60 Hz take", 60.0, n60, (), TAKE), ("60 Hz take off", 60.0, n60, off, TAKE),
             ("1 kHz", 1000.0, n1k, (), "random"), ("1 kHz off", 1000.0, n1k, off, "random"),
             ("flat out", 0.0, int(20000 * scale), (), "random")]
    tmp = Path(tempfile.mkdtemp(prefix="ombench", dir="/tmp"))
    print(f"('off': --no-prewarm; 'take': the natural faces of the bundled take {TAKE}, the others uniform random)")
    print(f"{'case':<14} {'floor p50':>10} {'floor p99':>10} {'daemon p50':>11} {'daemon p99':>11} "
          f"{'added p50':>10} {'ratio p50':>9} {'in daemon p50/p99':>18} {'cpu/frame':>10} {'prewarmed':>9}   "
          "frames (floor / daemon received, daemon superseded)")
    added, cpu, p50 = {}, {}, {}
    for label, rate, count, flags, faces in cases:
        floor = run_case("floor", rate, count, tmp, a.model, faces=faces)
        daemon = run_case("daemon", rate, count, tmp, a.model, flags, faces)
        added[label] = (daemon["p50"] - floor["p50"], daemon["p50"] / floor["p50"])
        cpu[label], p50[label] = daemon["cpu_us"], daemon["p50"]
        print(f"{label:<14} {floor['p50']:>8.0f}us {floor['p99']:>8.0f}us {daemon['p50']:>9.0f}us "
              f"{daemon['p99']:>9.0f}us {daemon['p50'] - floor['p50']:>8.0f}us {daemon['p50'] / floor['p50']:>8.2f}x"
              f" {daemon['inside']:>18} {daemon['cpu_us']:>8.0f}us {daemon['prewarmed']:>9}   "
              f"{floor['n']}/{count} / {daemon['n']}/{count}, {daemon['superseded']}", flush=True)
    for n in (1, 4):
        fin, fout = throughput(n, 2.0 if a.quick else 4.0, tmp, a.model)
        print(f"throughput, {n} source(s) flat out: {fin:,.0f} frames/s in, {fout:,.0f} frames/s out "
              f"(latest wins per source: out <= in)", flush=True)
    costs = stage_costs(a.model)
    print("per-frame work, warm, median: " + ", ".join(f"{k} {v:.1f} us" for k, v in costs.items())
          + f"; total {sum(costs.values()):.1f} us")
    starts = start_to_serving(tmp, a.model)
    print(f"start to serving after kill -9 (stale sockets left): {', '.join(f'{t:.2f}' for t in starts)} s")
    us, ratio = added["60 Hz"]
    print(f"daemon's added latency over two bare pyzmq hops, p50 at 60 Hz: {us:.0f} us ({ratio:.2f}x the floor); "
          f"target <= 300 us: {'met' if us <= 300 else 'NOT met'}")
    for case, faces in (("60 Hz", "random faces"), ("60 Hz take", f"{TAKE}'s natural faces")):
        on, off_us = added[case][0], added[f"{case} off"][0]
        extra = cpu[case] - cpu[f"{case} off"]
        vs = f"{on / off_us:.2f}x" if off_us > 0 else "no ratio: added <= 0 off"
        print(f"prewarm at 60 Hz, {faces}: added p50 {on:.0f} us on vs {off_us:.0f} us off ({vs}); daemon p50 "
              f"{p50[case]:.0f} vs {p50[f'{case} off']:.0f} us ({p50[case] / p50[f'{case} off']:.2f}x); CPU per "
              f"frame {cpu[case]:.0f} us on vs {cpu[f'{case} off']:.0f} us off ({extra:+.0f} us a frame, "
              f"{extra * 60 / 1e4:+.2f} % of a core)")
    print("targets: added p50 <= 300 us over the floor at 60 Hz; daemon p99 <= 1000 us at 1 kHz")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
