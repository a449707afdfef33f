"""A stand-in driver process for the daemon tests: publishes RawFrames on a real socket (PUB connects, like a driver).

    python daemon_publisher.py ENDPOINT --source S [--channels a,b|all] [--pattern const|sine] [--value V]
                               [--rate HZ (0: flat out)] [--count N (0: until killed)]

Prints ``connected`` once ZeroMQ reports the connection, then publishes; on SIGTERM it stops and prints ``sent N``.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import numpy as np
import zmq
from zmq.utils.monitor import recv_monitor_message

from onmodel.schema import ARKIT_NAMES, N_CHANNELS, index_of
from onmodel.wire import RawFrame


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("endpoint")
    p.add_argument("--source", required=True)
    p.add_argument("--channels", default="all")
    p.add_argument("--pattern", choices=("const", "sine"), default="sine")
    p.add_argument("--value", type=float, default=0.5)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--count", type=int, default=0)
    p.add_argument("--hwm", type=int, default=64)  # what the driver host sets (drivers/host.py SEND_HWM)
    args = p.parse_args()
    names = ARKIT_NAMES if args.channels == "all" else args.channels.split(",")
    idx = np.array([index_of(n) for n in names])
    mask = sum(1 << int(i) for i in idx)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))

    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, args.hwm)
    pub.setsockopt(zmq.LINGER, 1000)
    monitor = pub.get_monitor_socket(zmq.EVENT_CONNECTED)
    pub.connect(args.endpoint)
    recv_monitor_message(monitor)
    time.sleep(0.2)  # let the (empty) subscription settle on the daemon's SUB side
    print("connected", flush=True)
    weights = np.zeros(N_CHANNELS, np.float32)
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    next_t = time.perf_counter()
    seq = 0
    while not stop[0] and (args.count == 0 or seq < args.count):
        if args.pattern == "sine":
            weights[idx] = 0.5 + 0.4 * np.sin(seq * 0.05 + idx)
        else:
            weights[idx] = args.value
        pub.send(RawFrame(source=args.source, seq=seq, weights=weights, mask=mask,
                          t_capture_ns=time.time_ns()).to_bytes())
        seq += 1
        if period:
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    print(f"sent {seq}", flush=True)
    monitor.close()
    pub.close()
    ctx.term()
    return 0


if __name__ == "__main__":
    sys.exit(main())
