"""Control requests to the stage's daemons from the stage host, one per line, for the test to read quickly.

    python ask.py KEY|- ENDPOINT...

Reads lines ``INDEX OP`` on stdin and writes the JSON reply of daemon INDEX (its control ENDPOINT, reached with this
host's key KEY, as `onmodel ctl --curve-server KEY --curve-key KEY` would; ``-``: no CURVE, a loopback stage) as one
line on stdout. Keeps its sockets
open, so a request costs milliseconds instead of a process start.
"""

from __future__ import annotations

import json
import sys

from onmodel.daemon.client import ControlClient
from onmodel.errors import RequestTimeout
from onmodel.keys import ClientKeys


def main() -> int:
    keys = None if sys.argv[1] == "-" else ClientKeys.load(sys.argv[1], sys.argv[1])
    clients = [ControlClient(endpoint, timeout_s=5.0, curve=keys) for endpoint in sys.argv[2:]]
    for line in sys.stdin:
        index, op = line.split()
        try:
            reply = clients[int(index)].request(op)
        except RequestTimeout as err:
            reply = {"ok": False, "error": str(err)}
        print(json.dumps(reply), flush=True)
    for client in clients:
        client.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
