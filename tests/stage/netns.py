"""Hosts for the stage tests: Linux network namespaces on one private LAN, made and removed by the test.

The stage host holds the LAN's switch (a bridge); every other host is joined to it by its own veth pair, so cutting
one host's cable (its veth down) leaves the others connected. Addresses are 10.231.0.0/24 inside namespaces this
class creates, nothing else: traffic never leaves them. Names carry the test run's pid and a random tag, so parallel
runs never collide, and :meth:`Hosts.close` removes every namespace (and with them their links) even after a failure.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

SUBNET = "10.231.0"
STAGE = "stage"


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"omprobe{os.getpid()}{secrets.token_hex(2)}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


class Hosts:
    """A stage host with a bridge, and hosts joined to it; each host's address is ``address(name)``."""

    def __init__(self, workdir: Path) -> None:
        self.tag = f"om{os.getpid()}{secrets.token_hex(3)}"
        self.workdir = workdir
        self._addresses: dict[str, str] = {}
        self._namespaces: list[str] = []
        self._procs: list[subprocess.Popen[Any]] = []
        self._add_namespace(STAGE)
        _ip("-n", self.ns(STAGE), "link", "add", "br0", "type", "bridge")
        _ip("-n", self.ns(STAGE), "addr", "add", f"{SUBNET}.1/24", "dev", "br0")
        _ip("-n", self.ns(STAGE), "link", "set", "br0", "up")
        self._addresses[STAGE] = f"{SUBNET}.1"

    def ns(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def address(self, host: str) -> str:
        return self._addresses[host]

    def _add_namespace(self, host: str) -> None:
        _ip("netns", "add", self.ns(host))
        self._namespaces.append(self.ns(host))
        _ip("-n", self.ns(host), "link", "set", "lo", "up")

    def add(self, host: str) -> str:
        """A host on the LAN (its cable: ``eth0`` there, ``v-HOST`` on the stage's bridge); its address."""
        self._add_namespace(host)
        port = f"v{len(self._addresses)}"
        _ip("link", "add", "eth0", "netns", self.ns(host), "type", "veth", "peer", "name", port, "netns",
            self.ns(STAGE))
        _ip("-n", self.ns(STAGE), "link", "set", port, "master", "br0")
        _ip("-n", self.ns(STAGE), "link", "set", port, "up")
        address = f"{SUBNET}.{len(self._addresses) + 1}"
        _ip("-n", self.ns(host), "addr", "add", f"{address}/24", "dev", "eth0")
        _ip("-n", self.ns(host), "link", "set", "eth0", "up")
        self._addresses[host] = address
        return address

    def cable(self, host: str, connected: bool) -> None:
        """Plug (``connected``) or pull ``host``'s cable: its veth up or down."""
        _ip("-n", self.ns(host), "link", "set", "eth0", "up" if connected else "down")

    def home(self, host: str) -> Path:
        """The host's own config directory (its keys) and runtime directory live under this."""
        path = self.workdir / host
        (path / "run").mkdir(parents=True, exist_ok=True, mode=0o700)
        return path

    def env(self, host: str) -> dict[str, str]:
        home = self.home(host)
        return dict(os.environ, XDG_CONFIG_HOME=str(home / "config"), XDG_RUNTIME_DIR=str(home / "run"),
                    OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")

    def run(self, host: str, argv: list[str], timeout_s: float = 60) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["ip", "netns", "exec", self.ns(host), *argv], env=self.env(host), capture_output=True,
                              text=True, timeout=timeout_s)

    def start(self, host: str, argv: list[str], log: str | None = None, stdout: int | IO[Any] | None = None,
              stdin: int | None = None) -> subprocess.Popen[str]:
        """``argv`` running on ``host``; its output goes to ``log`` (a file in the work directory) or ``stdout``."""
        out: int | IO[Any] | None = stdout
        if log is not None:
            out = (self.workdir / log).open("w")
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns(host), *argv], env=self.env(host), stdout=out,
                                stderr=subprocess.STDOUT if log is not None else None, stdin=stdin, text=True)
        self._procs.append(proc)
        return proc

    def log(self, name: str) -> str:
        path = self.workdir / name
        return path.read_text(errors="replace") if path.exists() else ""

    def close(self) -> None:
        """Stop every process started here, then remove every namespace (their links go with them)."""
        for proc in self._procs:
            if proc.stdin is not None:
                proc.stdin.close()
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 15
        for proc in self._procs:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for ns in reversed(self._namespaces):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)
        self._namespaces.clear()
