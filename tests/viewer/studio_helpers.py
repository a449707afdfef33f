"""Helpers of the studio tests: ``onmodel studio`` as a real process, with the daemon and the refinement service it
starts on private endpoints, and a bookmark database of its own."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


class Studio:
    """``onmodel studio --port 0`` on ipc endpoints in ``folder``; ``url`` (token included) once started."""

    def __init__(self, folder: Path, *extra: str) -> None:
        self.folder = folder
        self.endpoints = {role: f"ipc://{folder}/{role}" for role in ("control", "input", "output", "refine")}
        self.db = folder / "bookmarks.sqlite"
        self.cmd = [sys.executable, "-m", "onmodel.cli", "studio", "--port", "0", "--db", str(self.db),
                    *[a for role, ep in self.endpoints.items() for a in (f"--{role}", ep)], *extra]
        self.env = dict(os.environ, **ENV, XDG_RUNTIME_DIR=str(folder))
        self.proc: subprocess.Popen[str] | None = None
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        self.url = self.base = self.token = ""

    def start(self, timeout_s: float = 180.0) -> Studio:
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env=self.env)
        threading.Thread(target=self._read, daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while not self.url:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the studio did not start:\n" + "".join(self.output))
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line.startswith("http://"):
                self.url = line.strip()
                self.base, _, self.token = self.url.partition("/?token=")
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM the studio (it stops the services it started) and wait."""
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def __enter__(self) -> Studio:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def chromium_path() -> str | None:
    """Debian's chromium, which the browser tests drive (never a browser Playwright downloads)."""
    import shutil

    return shutil.which("chromium")


#: Software WebGL (SwiftShader) on a machine without a GPU.
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
