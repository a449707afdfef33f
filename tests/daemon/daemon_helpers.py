"""Helpers of the daemon tests: small real model bundles, and the daemon and a stand-in driver as real processes."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onmodel.daemon.client import ControlClient
from onmodel.daemon.config import load_config
from onmodel.errors import ConfigError, RequestTimeout
from onmodel.projector.bundle import RegionSpec, save_bundle
from onmodel.schema import DEFAULT_REGIONS

PUBLISHER = Path(__file__).with_name("daemon_publisher.py")

HIDDEN = {"top": (7, 4, 7), "bottom": (12, 7, 12)}


def make_bundle(path: Path, seed: int) -> Path:
    """A two-region bundle (top 7-4-7, bottom 12-7-12, gaze passed through) with weights drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    specs, weights = [], {}
    for name, hidden in HIDDEN.items():
        channels = DEFAULT_REGIONS[name]
        specs.append(RegionSpec(name=name, channels=channels, hidden=hidden))
        sizes = (len(channels), *hidden, len(channels))
        weights[name] = [(rng.normal(0, 0.5, (a, b)), rng.normal(0, 0.1, b))
                         for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    return save_bundle(path, specs, weights, passthrough=DEFAULT_REGIONS["gaze"], corpus=[],
                       training={"seed": seed}, metrics={})




def assert_bad_config(tmp_path: Path, text: str, message: str) -> None:
    """A config file holding ``text`` is refused with an error naming the file and saying ``message``."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value) and message in str(err.value), str(err.value)


def child_env(runtime_dir: Path) -> dict[str, str]:
    """Environment of child processes: one BLAS thread, and a private runtime dir (default endpoints go there)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               XDG_RUNTIME_DIR=str(runtime_dir), PYTHONUNBUFFERED="1")
    return env


#: Directories made by short_dir, removed at the end of the session (conftest).
SHORT_DIRS: list[Path] = []


def short_dir() -> Path:
    """A fresh short directory for ipc sockets (a Unix socket path must stay under ~107 bytes)."""
    path = Path(tempfile.mkdtemp(prefix="omd", dir="/tmp"))
    SHORT_DIRS.append(path)
    return path


class Daemon:
    """``onmodel daemon`` as a real child process on private ipc endpoints; a context manager that SIGTERMs it."""

    def __init__(self, model: Path, *extra: str, osc: str | None = None, sock_dir: Path | None = None,
                 log: Path | None = None) -> None:
        self.dir = sock_dir or short_dir()
        self.input, self.output, self.control = (f"ipc://{self.dir}/{n}" for n in ("in", "out", "ctl"))
        self.log = log or self.dir / "daemon.log"
        self.cmd = [sys.executable, "-m", "onmodel.cli", "daemon", "--model", str(model), "--input-endpoint",
                    self.input, "--output-endpoint", self.output, "--control-endpoint", self.control, "-v",
                    *(["--osc", osc] if osc else ["--no-osc"]), *extra]
        self.env = child_env(self.dir)
        self.proc: subprocess.Popen[bytes] | None = None
        self.client = ControlClient(self.control, timeout_s=5.0)

    def start(self, timeout_s: float = 30.0) -> Daemon:
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(self.cmd, stdout=log, stderr=log, env=self.env)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"daemon exited with {self.proc.returncode}:\n{self.log_text()}")
            try:
                self.client.request("ping", timeout_s=0.3)
                return self
            except RequestTimeout:
                continue
        self.proc.kill()  # never leave a daemon behind a failed test
        self.proc.wait()
        raise RuntimeError(f"daemon did not answer within {timeout_s} s:\n{self.log_text()}")

    def ctl(self, cmd: str, **fields: Any) -> dict[str, Any]:
        return self.client.request(cmd, **fields)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def terminate(self, timeout_s: float = 15.0) -> int:
        assert self.proc is not None
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=timeout_s)

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def __enter__(self) -> Daemon:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.terminate()


class Publisher:
    """tests/daemon/daemon_publisher.py as a real child process (a stand-in driver with a chosen mask)."""

    def __init__(self, endpoint: str, source: str, *args: str, env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen([sys.executable, str(PUBLISHER), endpoint, "--source", source, *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if line.strip() != "connected":
            raise RuntimeError(f"publisher failed: {line}{self.proc.stdout.read()}")

    def wait(self, timeout_s: float = 60.0) -> int:
        """Frames sent, once the publisher ends by itself (--count)."""
        out, _ = self.proc.communicate(timeout=timeout_s)
        return int(out.split()[-1])

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        return self.wait()

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


def wait_for(predicate: Any, timeout_s: float = 10.0, interval_s: float = 0.05) -> Any:
    """Poll ``predicate`` until it returns something truthy (returned) or the timeout passes (AssertionError)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"condition not met within {timeout_s} s")


UP = [sys.executable, "-m", "onmodel.cli", "up", "--driver", "replay", "--no-osc", "--no-studio"]
#: How long up may take to show frames flowing: it starts a daemon and a driver, slow on a loaded 2-core machine.
SERVING_WITHIN_S = 90


class RunningUp:
    """``onmodel up`` in the background, its output (stdout and stderr) read by a thread so the pipe never fills."""

    def __init__(self, *args: str, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen([*UP, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                     text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen = ""
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout or ():
            self.lines.put(line)

    def until_serving(self) -> None:
        """Wait for a status line with distances: frames went driver -> daemon -> up."""
        deadline = time.monotonic() + SERVING_WITHIN_S
        while "distance" not in self.seen:
            assert self.proc.poll() is None and time.monotonic() < deadline, f"up did not serve:\n{self.seen}"
            try:
                self.seen += self.lines.get(timeout=1)
            except queue.Empty:
                pass

    def stop(self) -> str:
        """Ctrl-C, as a user stops it; everything it printed."""
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=60)
        self.reader.join(timeout=30)  # the pipe closes once up and its children are gone
        while not self.lines.empty():
            self.seen += self.lines.get_nowait()
        return self.seen
