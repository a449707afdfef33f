"""A host on the stage's LAN without trusted keys, trying for a few seconds to join a performer's daemon.

    python stranger.py --input ENDPOINT --output ENDPOINT --server-key FILE [--seconds S]

It knows the daemon's public key (that is public) and has a key of its own the stage never trusted. It publishes
frames to the input with that key, and subscribes to the output with it and without CURVE at all. Prints one JSON
line: frames it tried to send, messages each subscription received, and the handshakes the daemon refused.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import zmq
import zmq.auth
from zmq.utils.monitor import recv_monitor_message

from onmodel.schema import N_CHANNELS
from onmodel.wire import RawFrame

_FAILED = (zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
           | zmq.EVENT_HANDSHAKE_FAILED_AUTH)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--input", required=True)
    p.add_argument("--output", required=True)
    p.add_argument("--server-key", required=True)
    p.add_argument("--seconds", type=float, default=3.0)
    args = p.parse_args()
    server_public, _ = zmq.auth.load_certificate(args.server_key)
    public, secret = zmq.curve_keypair()  # a key nobody trusts
    ctx = zmq.Context()

    def keyed(sock: zmq.Socket) -> zmq.Socket:
        sock.curve_serverkey, sock.curve_publickey, sock.curve_secretkey = server_public, public, secret
        return sock

    pub = keyed(ctx.socket(zmq.PUB))
    pub_events = pub.get_monitor_socket(_FAILED | zmq.EVENT_HANDSHAKE_SUCCEEDED)
    pub.connect(args.input)
    subs = {"keyed": keyed(ctx.socket(zmq.SUB)), "plain": ctx.socket(zmq.SUB)}
    for sock in subs.values():
        sock.setsockopt(zmq.SUBSCRIBE, b"")
        sock.connect(args.output)
    received = dict.fromkeys(subs, 0)
    refused = succeeded = sent = 0
    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        frame = RawFrame(source="stranger", seq=sent, weights=np.full(N_CHANNELS, 0.9, np.float32),
                         t_capture_ns=time.time_ns())
        pub.send(frame.to_bytes())
        sent += 1
        for name, sock in subs.items():
            while sock.poll(0):
                sock.recv()
                received[name] += 1
        while pub_events.poll(0):
            event = recv_monitor_message(pub_events)["event"]
            refused += bool(event & _FAILED)
            succeeded += event == zmq.EVENT_HANDSHAKE_SUCCEEDED
        time.sleep(1 / 60)
    print(json.dumps({"sent": sent, "received": received, "refused": refused, "succeeded": succeeded}), flush=True)
    pub_events.close()
    for sock in (pub, *subs.values()):
        sock.close(linger=0)
    ctx.term()
    return 0


if __name__ == "__main__":
    sys.exit(main())
