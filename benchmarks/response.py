"""Cost per frame of the per-shape response on the daemon's output path, against that path without it (same run).

    python benchmarks/response.py

The output path is what the daemon does per frame after the manifold: the VMC frame (perfect-sync names, with a
pose) to one OSC target and a Live Link Face packet to one Live Link target, encoded and sent over loopback UDP to
sockets that are bound (so every send succeeds) and never read. The response is a demanding one on each target:
the VMC one mirrors the face, applies a dead zone and a gamma to every shape and a piecewise-linear curve to four;
the Live Link one a gain to every shape and a gamma to two. The rows alternate the two paths in rounds, and each
row is the best of its rounds' medians: the machine is shared, so the least disturbed pass is the closest to the
code's own cost.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

import numpy as np

from onmodel.daemon.config import LiveLinkTarget, OscTarget
from onmodel.daemon.livelink import LiveLinkSender
from onmodel.daemon.osc_out import OscSender
from onmodel.daemon.response import Responses, ResponseSpec
from onmodel.pose import Pose

VSEEFACE = {"mirror": True, "dead_zone": 0.03, "gamma": 0.9, "shapes": {
    name: {"curve": [[0, 0], [0.3, 0.45], [0.7, 0.85], [1, 1]]}
    for name in ("mouthSmileLeft", "mouthSmileRight", "eyeBlinkLeft", "eyeBlinkRight")}}
UNREAL = {"gain": 1.1, "shapes": {"jawOpen": {"gamma": 0.8}, "mouthFunnel": {"gamma": 1.2}}}


def median_us(fn: Callable[[], object], n: int) -> float:
    ts = np.empty(n)
    for i in range(n):
        t = time.perf_counter_ns()
        fn()
        ts[i] = time.perf_counter_ns() - t
    return float(np.median(ts) / 1e3)


def output_path(responses: Responses | None, vmc_port: int, livelink_port: int) -> tuple[OscSender, LiveLinkSender]:
    shaped = responses is not None
    osc = OscSender([OscTarget("127.0.0.1", vmc_port, names="perfectsync", response="vseeface" if shaped else None)],
                    2, responses)
    livelink = LiveLinkSender([LiveLinkTarget("127.0.0.1", livelink_port, response="unreal" if shaped else None)],
                              responses)
    return osc, livelink


def main() -> None:
    rng = np.random.default_rng(0)
    faces = rng.random((64, 52)).astype(np.float32)
    d = np.zeros(2, np.float32)
    pose = Pose.from_euler((0.3, -0.1, 0.05), (0.1, 0.05, 0.0), (0.1, 0.05, 0.0))
    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in sinks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sinks]
    responses = Responses({"vseeface": ResponseSpec.parse(VSEEFACE, "vseeface"),
                           "unreal": ResponseSpec.parse(UNREAL, "unreal")})
    paths = {"without a response (baseline)": output_path(None, *ports),
             "with a response on each target": output_path(responses, *ports)}
    k = [0]

    def frame(osc: OscSender, livelink: LiveLinkSender) -> Callable[[], None]:
        def run() -> None:
            x = faces[k[0] & 63]
            k[0] += 1
            osc.send(x, d, d, pose)
            livelink.send(x, pose, time.time_ns())
        return run

    runs = {name: frame(*senders) for name, senders in paths.items()}
    best = {name: np.inf for name in runs}
    for _ in range(5):  # rounds, alternating, so a busy spell hits both paths alike
        for name, run in runs.items():
            median_us(run, 300)  # warm-up
            best[name] = min(best[name], median_us(run, 3_000))
    shape_only = {name: min(median_us(lambda n=name: responses.shaped(n, faces[k[0] & 63]), 5_000) for _ in range(3))
                  for name in ("vseeface", "unreal")}
    baseline = best["without a response (baseline)"]
    print(f"{'output path per frame (VMC + Live Link)':<42} {'median':>9} {'vs baseline':>12}")
    for name, us in best.items():
        print(f"{name:<42} {us:>7.2f}us {us / baseline:>11.2f}x")
    for name, us in shape_only.items():
        print(f"  the {name} response alone{'':<{21 - len(name)}} {us:>7.2f}us {us / baseline:>11.2f}x")
    for senders in paths.values():
        for sender in senders:
            sender.close()
    for s in sinks:
        s.close()


if __name__ == "__main__":
    main()
