"""The third-party example driver: pip-installed into this venv, listed by `onmodel drive --list`, publishing
through the host to a real SUB. Uninstalled afterwards."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onmodel.schema import INDEX, mask_of
from tests.drivers.helpers import ONMODEL, LogReader, Subscriber, host_env

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "onmodel-example-driver"
DIST = "onmodel-example-driver"


def _pip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", *args],
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if _pip("show", DIST).returncode == 0:
        pytest.skip(f"{DIST} is already installed in this environment; not touching someone else's install")
    # Build from a copy: setuptools writes build/ and *.egg-info next to the sources otherwise.
    src = tmp_path_factory.mktemp("example") / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    out = _pip("install", "--no-deps", "--no-build-isolation", str(src))
    assert out.returncode == 0, out.stdout + out.stderr
    try:
        yield
    finally:
        out = _pip("uninstall", "-y", DIST)
        assert out.returncode == 0, out.stdout + out.stderr


def test_the_example_is_listed(installed):
    out = subprocess.run([ONMODEL, "drive", "--list"], capture_output=True, text=True, timeout=60, env=host_env())
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("breathing"))
    assert line.split(None, 2) == [
        "breathing", "available", "example plugin: a slow breathing motion (sine wave on jawOpen and the nostrils)"]
    assert f"(from {DIST}, onmodel_example_driver:BreathingDriver)" in out.stdout


def test_the_example_publishes_through_the_host(installed):
    sub = Subscriber()
    proc = subprocess.Popen([ONMODEL, "drive", "breathing", "--period", "0.5", "--depth", "0.3", "--fps", "60",
                             "--input", sub.endpoint, "--control", "", "-v"], stderr=subprocess.PIPE, text=True,
                            env=host_env())
    log = LogReader(proc)
    try:
        frames = sub.wait_for(lambda fs: len(fs) >= 60, timeout=30)  # a second: two breaths
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=15)
        sub.close()
    assert rc == 0, log.text()
    assert {f.mask for f in frames} == {mask_of(["jawOpen", "noseSneerLeft", "noseSneerRight"])}
    assert all(f.source.startswith("breathing-") for f in frames)
    jaw = np.array([f.weights[INDEX["jawOpen"]] for f in frames])
    assert jaw.min() < 0.05 and 0.25 < jaw.max() <= 0.3 + 1e-6  # it breathes, within its depth
    np.testing.assert_allclose([f.weights[INDEX["noseSneerLeft"]] for f in frames], jaw / 3, atol=1e-6)
