"""The third-party example drivers: pip-installed into this venv as the guide says, listed by `onmodel drive --list`,
publishing through the host to a real SUB, and the event-driven one's held value kept alive at a real daemon.
Uninstalled afterwards."""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from onmodel.schema import INDEX, mask_of
from onmodel.subscriber import FrameSubscriber
from tests.daemon.daemon_helpers import Daemon, make_bundle, wait_for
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
    # as the guide says: into the environment that has onmodel, whose install satisfies the plugin's dependency;
    # --no-index proves nothing is fetched (onmodel is on no index), --no-build-isolation uses this setuptools
    out = _pip("install", "--no-index", "--no-build-isolation", str(src))
    assert out.returncode == 0, out.stdout + out.stderr
    try:
        yield
    finally:
        out = _pip("uninstall", "-y", DIST)
        assert out.returncode == 0, out.stdout + out.stderr


def test_the_examples_are_listed(installed):
    out = subprocess.run([ONMODEL, "drive", "--list"], capture_output=True, text=True, timeout=60, env=host_env())
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("breathing"))
    assert line.split(None, 2) == [
        "breathing", "available", "example plugin: a slow breathing motion (sine wave on jawOpen and the nostrils)"]
    assert f"(from {DIST}, onmodel_example_driver:BreathingDriver)" in out.stdout
    assert f"(from {DIST}, onmodel_example_driver:UdpTextDriver)" in out.stdout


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


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_an_event_driven_plugins_held_value_survives_at_the_daemon(installed, tmp_path):
    """One datagram sets jawOpen, then the controller is silent: the daemon still has the value 10 s later (the host
    re-publishes the held state), and it goes stale only once the driver stops."""
    port = _free_udp_port()
    held_s = 10.0
    with Daemon(make_bundle(tmp_path / "model", seed=3), "--mode", "off") as d, FrameSubscriber(d.output) as sub:
        driver = subprocess.Popen([ONMODEL, "drive", "udp-text", "--port", str(port), "--input", d.input,
                                   "--control", "", "--source-id", "knob", "-v"], stderr=subprocess.PIPE, text=True,
                                  env=d.env)
        log = LogReader(driver)
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as controller:
                def arrived() -> bool:  # the driver binds its port when it opens: send until the value is there
                    controller.sendto(b"jawOpen=0.4\nnoSuchShape=1\n", ("127.0.0.1", port))
                    frame = sub.latest(timeout_s=0.3)
                    return frame is not None and abs(frame.raw[INDEX["jawOpen"]] - 0.4) < 1e-6
                wait_for(arrived, 60)
            log.wait_for("skipped 'noSuchShape=1'")  # a bad line is said and skipped, the driver lives on
            start = time.monotonic()
            held = []
            while time.monotonic() - start < held_s:  # the controller says nothing more
                frame = sub.next(timeout_s=2.0)
                assert frame is not None, f"no frame for 2 s after {time.monotonic() - start:.1f} s of silence"
                held.append(frame.raw[INDEX["jawOpen"]])
            knob = d.ctl("stats")["sources"]["knob"]
        finally:
            driver.send_signal(signal.SIGTERM)
            rc = driver.wait(timeout=15)
        assert rc == 0, log.text()
        assert len(held) >= 10 and np.allclose(held, 0.4, atol=1e-6), held  # every frame of the 10 s holds it
        assert knob["stale"] is False
        assert "frames_kept_alive=" in log.text() and "frames_kept_alive=0," not in log.text()
        # with the driver gone, the silence is a lost source again: the daemon eases the jaw to neutral
        wait_for(lambda: (f := sub.latest(timeout_s=0.5)) is not None and f.raw[INDEX["jawOpen"]] == 0.0, 30)
