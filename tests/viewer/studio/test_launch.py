"""Starting the studio: the natural threshold it reads, and ``onmodel up`` starting it and printing its URL."""

from __future__ import annotations

import json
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

from onmodel.viewer.studio.launch import FALLBACK_THRESHOLD, natural_threshold
from tests.viewer.studio.helpers import ENV

URL = re.compile(r"^http://127\.0\.0\.1:\d+/\?token=[\w-]{20,}$")


def _model_with(tmp_path: Path, **fields: object) -> Path:
    from importlib import resources

    manifest = json.loads(resources.files("onmodel.projector").joinpath("models/default/manifest.json").read_text())
    manifest.pop("projection", None)
    manifest.update(fields)
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    return tmp_path


def test_the_threshold_comes_from_the_manifests_natural_band_else_the_fallback_says_so(tmp_path: Path) -> None:
    regions = ["top", "bottom"]
    band = natural_threshold(_model_with(tmp_path, projection={"natural_band": {"top": 0.21, "bottom": 0.34}}),
                             regions)
    assert band.values == {"top": 0.21, "bottom": 0.34} and "calibrated natural band" in band.source
    sha = json.loads((tmp_path / "manifest.json").read_text())["weights_sha256"]
    assert natural_threshold(tmp_path, regions, daemon_model=sha[:12]).values == band.values
    other = natural_threshold(tmp_path, regions, daemon_model="0123456789ab")
    assert other.values == {"top": FALLBACK_THRESHOLD, "bottom": FALLBACK_THRESHOLD} and "0123456789ab" in other.source
    partial = tmp_path / "partial"
    partial.mkdir()
    lacking = natural_threshold(_model_with(partial, projection={"natural_band": {"top": 0.21}}), regions)
    assert lacking.values == {"top": FALLBACK_THRESHOLD, "bottom": FALLBACK_THRESHOLD}
    bare = tmp_path / "bare"
    bare.mkdir()
    fallback = natural_threshold(_model_with(bare), regions)
    assert fallback.values == {"top": FALLBACK_THRESHOLD, "bottom": FALLBACK_THRESHOLD}
    assert "fallback" in fallback.source and "no calibrated" in fallback.source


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
