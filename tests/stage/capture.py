"""Everything that crosses one host's cable, read with a raw AF_PACKET socket (run it inside the host's namespace).

    python capture.py IFACE OUT.json [--max-packets N] [--max-seconds S]

Prints ``capturing`` once the socket is bound, stops on SIGTERM (or at either limit), and writes per TCP flow
(``src:port>dst:port``) the payload bytes in order of capture (base64), and per UDP destination port the number of
datagrams. IPv4 only: the stage tests' LAN has nothing else.
"""

from __future__ import annotations

import argparse
import base64
import json
import select
import signal
import socket
import struct
import sys
import time

ETH_P_ALL = 0x0003


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("iface")
    p.add_argument("out")
    p.add_argument("--max-packets", type=int, default=500_000)
    p.add_argument("--max-seconds", type=float, default=120.0)
    args = p.parse_args()
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind((args.iface, 0))
    print("capturing", flush=True)
    tcp: dict[str, bytearray] = {}
    udp: dict[int, int] = {}
    packets = 0
    end = time.monotonic() + args.max_seconds
    while not stop[0] and packets < args.max_packets and time.monotonic() < end:
        if not select.select([sock], [], [], 0.1)[0]:
            continue
        frame = sock.recv(65535)
        packets += 1
        if len(frame) < 34 or frame[12:14] != b"\x08\x00":
            continue
        ip = frame[14:]
        ihl = (ip[0] & 0x0F) * 4
        total = struct.unpack("!H", ip[2:4])[0]
        proto, src, dst = ip[9], socket.inet_ntoa(ip[12:16]), socket.inet_ntoa(ip[16:20])
        body = ip[ihl:total]
        if proto == 6 and len(body) >= 20:
            sport, dport = struct.unpack("!HH", body[:4])
            payload = body[(body[12] >> 4) * 4:]
            if payload:
                tcp.setdefault(f"{src}:{sport}>{dst}:{dport}", bytearray()).extend(payload)
        elif proto == 17 and len(body) >= 8:
            dport = struct.unpack("!H", body[2:4])[0]
            udp[dport] = udp.get(dport, 0) + 1
    with open(args.out, "w") as fh:
        json.dump({"packets": packets, "udp": udp,
                   "tcp": {flow: base64.b64encode(bytes(data)).decode() for flow, data in tcp.items()}}, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
