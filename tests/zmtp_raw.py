"""A ZeroMQ peer written at the byte level (ZMTP 3.0, NULL mechanism), for the attacks a well-behaved libzmq peer
cannot send: a multipart message that never ends, parts of any size, any flags.

Only the greeting and the READY command are spoken; after them :meth:`RawPeer.frame` writes frames as given.
"""

from __future__ import annotations

import socket
import struct
from pathlib import Path

FLAG_MORE = 0x01
FLAG_LONG = 0x02
FLAG_COMMAND = 0x04


def greeting() -> bytes:
    """The 64-byte ZMTP 3.0 greeting of a NULL-mechanism client."""
    return b"\xff" + b"\x00" * 8 + b"\x7f" + bytes([3, 0]) + b"NULL".ljust(20, b"\x00") + b"\x00" + b"\x00" * 31


def frame(body: bytes, flags: int = 0) -> bytes:
    """One frame: flags, a 1- or 8-byte size, the body."""
    if len(body) > 255:
        return bytes([flags | FLAG_LONG]) + struct.pack(">Q", len(body)) + body
    return bytes([flags]) + bytes([len(body)]) + body


def ready(socket_type: str) -> bytes:
    """The READY command announcing ``socket_type`` (``PUB``, ``REQ``...)."""
    prop = bytes([len(b"Socket-Type")]) + b"Socket-Type" + struct.pack(">I", len(socket_type)) + socket_type.encode()
    return frame(b"\x05READY" + prop, FLAG_COMMAND)


class RawPeer:
    """A connected raw socket to a ``tcp://host:port`` or ``ipc:///path`` endpoint, handshake done."""

    def __init__(self, endpoint: str, socket_type: str, timeout_s: float = 5.0) -> None:
        scheme, _, rest = endpoint.partition("://")
        if scheme == "ipc":
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self.sock.settimeout(timeout_s)
            self.sock.connect(str(Path(rest)))
        else:
            host, port = rest.rsplit(":", 1)
            self.sock = socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s)
        self.sock.sendall(greeting())
        self._read_exactly(64)  # the server's greeting
        self.sock.sendall(ready(socket_type))

    def _read_exactly(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError("peer closed during the handshake")
            data += chunk
        return data

    def send(self, data: bytes) -> bool:
        """Write raw bytes; False once the other side has closed the connection (it refused us)."""
        try:
            self.sock.sendall(data)
        except (TimeoutError, BrokenPipeError, ConnectionResetError):
            return False
        return True

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> RawPeer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def rss_bytes(pid: int) -> int:
    """Resident set size of process ``pid`` (VmRSS in /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")
