"""The engine host of the stage tests: what Unreal and a VMC app would receive, and a ZeroMQ subscriber, recorded.

    python engine_probe.py OUT.json --livelink HOST:PORT --vmc NAME=HOST:PORT ... --sub NAME=ENDPOINT ...
                           --curve-key KEY --curve-server KEY [--idle S] [--max-seconds S]

Live Link packets are decoded by pylivelinkface and VMC bundles by oscpy (decoders that are not onmodel's); the
ZeroMQ subscriptions use CURVE (keys by name from this host's config directory) unless no key is given. Prints
``ready`` once every subscription's handshake succeeded, then records until every stream has been quiet for
``--idle`` seconds after its first message (or ``--max-seconds``, or SIGTERM), and writes what arrived, with
arrival times, to OUT.json.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import time

import zmq
from oscpy.parser import read_packet
from pylivelinkface.pylivelinkface import FaceBlendShape, PyLiveLinkFace
from zmq.utils.monitor import recv_monitor_message

from onmodel.keys import ClientKeys
from onmodel.schema import ARKIT_NAMES
from onmodel.wire import CorrectedFrame


def _udp(text: str) -> socket.socket:
    host, _, port = text.rpartition(":")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind((host, int(port)))
    sock.setblocking(False)
    return sock


def decode(arrivals: list[tuple[int, str, str, bytes]]) -> dict[str, dict[str, list[object]]]:
    """What arrived, by protocol and stream: ZeroMQ frames (ours), Live Link by subject (pylivelinkface), VMC frames
    by port name (oscpy; a frame may span datagrams: its blendshapes count once Blend/Apply comes)."""
    record: dict[str, dict[str, list[object]]] = {"zmq": {}, "livelink": {}, "vmc": {}}
    pending: dict[str, dict[str, float]] = {}
    for t_ns, kind, name, data in arrivals:
        if kind == "zmq":
            f = CorrectedFrame.from_bytes(data)
            record["zmq"].setdefault(name, []).append([t_ns, f.seq, f.source, f.t_capture_ns, f.t_in_ns, f.t_out_ns,
                                                       f.mask, f.raw.tolist(), f.corrected.tolist()])
        elif kind == "livelink":
            found, face = PyLiveLinkFace.decode(data)
            if found:
                values = [face.get_blendshape(FaceBlendShape(i)) for i in range(52)]
                record["livelink"].setdefault(face.name, []).append([t_ns, values])
        else:
            blends = pending.setdefault(name, {})
            for address, _, values, _ in read_packet(data):
                if address == b"/VMC/Ext/Blend/Val":
                    blends[values[0].decode()] = values[1]
                elif address == b"/VMC/Ext/Blend/Apply":
                    record["vmc"].setdefault(name, []).append([t_ns, [blends.get(n) for n in ARKIT_NAMES]])
                    blends.clear()
    return record


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--livelink")
    p.add_argument("--vmc", action="append", default=[], metavar="NAME=HOST:PORT")
    p.add_argument("--sub", action="append", default=[], metavar="NAME=ENDPOINT")
    p.add_argument("--curve-key", help="this host's key (omitted: no CURVE, a daemon on loopback)")
    p.add_argument("--curve-server")
    p.add_argument("--idle", type=float, default=2.0)
    p.add_argument("--max-seconds", type=float, default=120.0)
    args = p.parse_args()
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    keys = ClientKeys.load(args.curve_server, args.curve_key) if args.curve_key else None
    ctx = zmq.Context()
    poller = zmq.Poller()
    subs: dict[zmq.Socket, str] = {}
    monitors = []
    for spec in args.sub:
        name, _, endpoint = spec.partition("=")
        sock = ctx.socket(zmq.SUB)
        sock.setsockopt(zmq.RCVHWM, 100_000)
        sock.setsockopt(zmq.SUBSCRIBE, b"")
        sock.setsockopt(zmq.HEARTBEAT_IVL, 250)
        sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, 1000)
        if keys is not None:
            keys.apply(sock)
        monitors.append(sock.get_monitor_socket(zmq.EVENT_HANDSHAKE_SUCCEEDED))
        sock.connect(endpoint)
        subs[sock] = name
        poller.register(sock, zmq.POLLIN)
    udp: dict[int, tuple[str, str, socket.socket]] = {}
    if args.livelink:
        ll = _udp(args.livelink)
        udp[ll.fileno()] = ("livelink", "", ll)
    for spec in args.vmc:
        name, _, where = spec.partition("=")
        sock = _udp(where)
        udp[sock.fileno()] = ("vmc", name, sock)
    for fd in udp:
        poller.register(fd, zmq.POLLIN)
    deadline = time.monotonic() + 60
    for monitor in monitors:  # every subscription keyed and accepted before the test starts its drivers
        while not monitor.poll(100):
            if time.monotonic() > deadline or stop[0]:
                print("handshake timed out", flush=True)
                return 1
        recv_monitor_message(monitor)
        monitor.close()
    print("ready", flush=True)

    # arrivals only while recording (a timestamp and the bytes: microseconds), decoded once it ends, so a slow
    # decoder on a loaded machine never delays the next arrival's timestamp
    arrivals: list[tuple[int, str, str, bytes]] = []
    last_seen: dict[str, float] = {}
    end = time.monotonic() + args.max_seconds
    expected = len(subs) + (1 if args.livelink else 0) + len(args.vmc)
    while not stop[0] and time.monotonic() < end:
        now = time.monotonic()
        if len(last_seen) == expected and all(now - t > args.idle for t in last_seen.values()):
            break
        for item, _ in poller.poll(100):
            if isinstance(item, zmq.Socket):
                kind, name, read = "zmq", subs[item], lambda s=item: s.recv(zmq.NOBLOCK)
            else:
                kind, name, sock = udp[item]
                read = sock.recv
            while True:
                try:
                    data = read(65536) if kind != "zmq" else read()
                except (zmq.Again, BlockingIOError):
                    break
                arrivals.append((time.time_ns(), kind, name, data))  # each message's own arrival time
            last_seen[f"{kind}:{name}"] = time.monotonic()
    record = decode(arrivals)
    with open(args.out, "w") as fh:
        json.dump(record, fh)
    for sock in subs:
        sock.close(linger=0)
    ctx.term()
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
