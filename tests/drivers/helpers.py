"""Helpers for the driver host tests: a real SUB that plays the daemon, plugins registered on the fly, JACK."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zmq
import zmq.auth

from onmodel.wire import RawFrame

#: The installed console script, run as its own process the way a user runs it.
ONMODEL = str(Path(sys.executable).with_name("onmodel"))
HERE = Path(__file__).resolve().parent


class Subscriber:
    """A SUB bound on loopback (the daemon's side of the input socket), receiving RawFrames on its own thread.

    It polls from the start, so the subscription reaches a connecting PUB at once (a SUB that nobody polls does not
    send its subscription, and the PUB drops everything meanwhile).
    """

    def __init__(self, curve_server: Path | None = None, curve_clients: Path | None = None) -> None:
        """``curve_server`` (a .key_secret file) and ``curve_clients`` (a directory of allowed public keys) make it
        a CURVE server, as the daemon is on a remote bind."""
        self._ctx = zmq.Context()
        self._auth = None
        self._sock = self._ctx.socket(zmq.SUB)
        if curve_server is not None:
            from zmq.auth.thread import ThreadAuthenticator

            self._auth = ThreadAuthenticator(self._ctx)
            self._auth.start()
            self._auth.configure_curve(domain="*", location=str(curve_clients))
            self._sock.curve_publickey, self._sock.curve_secretkey = zmq.auth.load_certificate(curve_server)
            self._sock.curve_server = True
        self._sock.subscribe(b"")
        port = self._sock.bind_to_random_port("tcp://127.0.0.1")
        self.endpoint = f"tcp://127.0.0.1:{port}"
        self.frames: list[RawFrame] = []
        self.arrivals: list[float] = []  # time.monotonic() of each frame
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._sock.poll(20):
                frame = RawFrame.from_bytes(self._sock.recv())
                with self._lock:
                    self.frames.append(frame)
                    self.arrivals.append(time.monotonic())

    def snapshot(self) -> list[RawFrame]:
        with self._lock:
            return list(self.frames)

    def wait_for(self, predicate: Callable[[list[RawFrame]], bool], timeout: float = 30.0) -> list[RawFrame]:
        """Wait until ``predicate(frames so far)``; AssertionError (with what came) on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            frames = self.snapshot()
            if predicate(frames):
                return frames
            time.sleep(0.02)
        frames = self.snapshot()
        raise AssertionError(f"timed out after {timeout} s; {len(frames)} frames received")

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._sock.close(linger=0)
        if self._auth is not None:
            self._auth.stop()
        self._ctx.term()


def write_plugin(site: Path, dist: str, entry_points: dict[str, str]) -> None:
    """Register ``entry_points`` (name -> "module:attr") in the onmodel.drivers group of a dist-info under ``site``."""
    info = site / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    lines = ["[onmodel.drivers]"] + [f"{name} = {target}" for name, target in entry_points.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")


def host_env(*paths: Path) -> dict[str, str]:
    """The environment of a host subprocess: ``paths`` (plugin site dirs) first on PYTHONPATH, one BLAS thread."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([*map(str, paths), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


class LogReader:
    """Collects a subprocess's stderr lines on a thread, so a test can wait for a line without blocking."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        assert proc.stderr is not None
        self._stream = proc.stderr
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for line in self._stream:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout: float = 30.0, after: int = 0) -> int:
        """Index of the first line at or after ``after`` containing ``text``; AssertionError on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for i, line in enumerate(self.lines[after:], after):
                if text in line:
                    return i
            time.sleep(0.02)
        raise AssertionError(f"no log line with {text!r} within {timeout} s; log:\n" + "\n".join(self.lines))

    def text(self) -> str:
        self._thread.join(timeout=5)
        return "\n".join(self.lines)


class JackServer:
    """A ``jackd -d dummy`` of our own (its own server name, so it never meets another JACK on the machine)."""

    def __init__(self) -> None:
        self.name = f"onmodel-test-{os.getpid()}"
        self.proc: subprocess.Popen[bytes] | None = None
        # jackd's log goes to a file: on a loaded machine it writes an error line for every late cycle, and a pipe
        # nobody reads fills up and blocks the server mid-write (messages lost, port closes hanging)
        self.log = tempfile.TemporaryFile()

    @staticmethod
    def missing() -> str | None:
        """Why JACK cannot run here, or None."""
        for tool in ("jackd", "jack_wait"):
            if shutil.which(tool) is None:
                return f"{tool} not found (apt-get install jackd2)"
        return None

    def start(self) -> str | None:
        """Start and wait for the server; the reason when it would not run."""
        self.proc = subprocess.Popen(["jackd", "-n", self.name, "--no-realtime", "-d", "dummy", "-r", "48000",
                                      "-p", "256"], stdout=subprocess.DEVNULL, stderr=self.log)
        ready = subprocess.run(["jack_wait", "-s", self.name, "-w", "-t", "10"], capture_output=True, text=True)
        if ready.returncode != 0 or self.proc.poll() is not None:
            err = self.stop()
            return f"jackd -d dummy did not start: {ready.stdout.strip()} {err}".strip()
        return None

    def log_size(self) -> int:
        """How much jackd has logged so far (a mark for :meth:`graph_failed_since`)."""
        return os.fstat(self.log.fileno()).st_size

    def graph_failed_since(self, mark: int) -> bool:
        """Whether jackd has said since ``mark`` that its process graph failed (a client stuck in its cycle): then
        no MIDI reaches any client, whatever the clients do. Read with pread: jackd writes through the same open
        file, so moving its offset would make it overwrite its own log."""
        size = self.log_size()
        return b"Process error" in os.pread(self.log.fileno(), max(0, size - mark), mark)

    def stop(self) -> str:
        """Stop the server; the end of its log."""
        if self.proc is None:
            return ""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        self.log.seek(0)
        err = self.log.read().decode(errors="replace")[-500:]
        self.log.close()
        return err
