"""Starting the studio: the natural threshold it reads, and ``onmodel up`` starting it and printing its URL."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from onmodel.viewer.studio.server import FALLBACK_THRESHOLD, natural_threshold
from tests.viewer.studio.helpers import ENV

URL = re.compile(r"^http://127\.0\.0\.1:\d+/\?token=[\w-]{20,}$")


def test_the_threshold_is_the_band_the_daemon_reports_else_the_fallback_says_so() -> None:
    state = {"model": "3f2a", "regions": ["top", "bottom"], "natural_band": {"top": 0.21, "bottom": 0.34}}
    band = natural_threshold(state)
    assert band.values == {"top": 0.21, "bottom": 0.34} and "calibrated natural band of model 3f2a" in band.source
    for lacking in ({"top": 0.21}, None, {"top": 0.21, "bottom": "x"}):
        fallback = natural_threshold({**state, "natural_band": lacking})
        assert fallback.values == {"top": FALLBACK_THRESHOLD, "bottom": FALLBACK_THRESHOLD}
        assert "fallback" in fallback.source and "3f2a" in fallback.source


def test_the_bundled_models_band_reaches_the_studio() -> None:
    from onmodel.daemon.config import FilterConfig, SmoothingConfig
    from onmodel.daemon.filter import FrameFilter
    from onmodel.projector.manifold import Manifold

    default = Manifold.load()
    band = natural_threshold(FrameFilter(default, FilterConfig(), SmoothingConfig()).state())
    assert band.values == pytest.approx(dict(zip(default.regions, default.natural_band().tolist(), strict=True)))


def _serving_in(runtime: Path) -> list[str]:
    """Command lines of live processes that use ``runtime`` (their environment names it)."""
    found = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if f"XDG_RUNTIME_DIR={runtime}".encode() in (proc / "environ").read_bytes() and \
                    (proc / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                found.append((proc / "cmdline").read_bytes().replace(b"\0", b" ").decode())
        except OSError:
            continue  # gone while we looked, or not ours to read
    return found


@pytest.mark.slow
def test_up_starts_the_studio_prints_its_url_and_stops_it(tmp_path: Path) -> None:
    runtime = Path(os.path.realpath("/tmp")) / f"omu{os.getpid()}"
    runtime.mkdir(mode=0o700)
    env = dict(os.environ, **ENV, XDG_RUNTIME_DIR=str(runtime), XDG_DATA_HOME=str(tmp_path))
    up = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "up", "--driver", "replay", "--no-osc",
                           "--studio-port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          env=env)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(up.stdout or ()), daemon=True).start()
    try:
        deadline = time.monotonic() + 180
        while not any(URL.match(line.strip()) for line in lines):
            assert up.poll() is None and time.monotonic() < deadline, "".join(lines)
            time.sleep(0.2)
        up.send_signal(signal.SIGINT)
        assert up.wait(timeout=60) == 0, "".join(lines)
        deadline = time.monotonic() + 20  # the studio stops the refinement service it started, and is stopped
        while _serving_in(runtime):
            assert time.monotonic() < deadline, _serving_in(runtime)
            time.sleep(0.2)
    finally:
        if up.poll() is None:
            up.kill()
        shutil.rmtree(runtime, ignore_errors=True)
