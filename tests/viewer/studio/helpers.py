"""Helpers of the studio tests: ``onmodel studio`` as a real process, with the daemon and the refinement service it
starts on private endpoints, and a bookmark database of its own."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from onmodel.paths import bundled_takes

ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


class Studio:
    """``onmodel studio --port 0`` on ipc endpoints in ``folder``; ``url`` (token included) once started."""

    def __init__(self, folder: Path, *extra: str) -> None:
        self.folder = folder
        self.endpoints = {role: f"ipc://{folder}/{role}" for role in ("control", "input", "output", "refine")}
        self.db = folder / "bookmarks.sqlite"
        self.cmd = ["--port", "0", "--db", str(self.db),
                    *[a for role, ep in self.endpoints.items() for a in (f"--{role}", ep)], *extra]
        self.env = dict(os.environ, **ENV, XDG_RUNTIME_DIR=str(folder), XDG_DATA_HOME=str(folder))
        self.proc: subprocess.Popen[str] | None = None
        self.output: list[str] = []
        self.url = self.base = self.token = ""

    def start(self, timeout_s: float = 180.0) -> Studio:
        from onmodel.viewer.studio.launch import start_child

        self.proc, self.url = start_child(self.cmd, self.env, timeout_s, self.output)
        self.base, _, self.token = self.url.partition("/?token=")
        return self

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

    @contextmanager
    def replaying(self) -> Iterator[subprocess.Popen[bytes]]:
        """The first bundled take replayed in a loop into the studio's daemon while the block runs."""
        replay = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "drive", "replay", str(bundled_takes()[0]),
                                   "--loop", "--input", self.endpoints["input"], "--control",
                                   self.endpoints["control"]], env=self.env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        try:
            yield replay
        finally:
            replay.terminate()
            replay.wait(timeout=10)

    def __enter__(self) -> Studio:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
