"""`onmodel up`'s choices: which driver, and the fall-back when a webcam yields nothing."""

from __future__ import annotations

import glob
import subprocess
import sys
import threading
from pathlib import Path

from daemon_helpers import Daemon, Publisher

from onmodel.daemon.up import _frames_arrive, choose_driver
from onmodel.paths import bundled_takes


def test_choose_driver() -> None:
    assert choose_driver("webcam", None) == ["webcam"]
    replay = choose_driver("replay", None)
    assert replay[:2] == ["replay", str(bundled_takes()[0])] and "--loop" in replay and "--noise" in replay
    assert choose_driver("replay", "take.csv")[1] == "take.csv"
    assert choose_driver("auto", None)[0] == ("webcam" if glob.glob("/dev/video*") else "replay")


def test_fall_back_when_the_driver_yields_nothing(bundle: Path) -> None:
    with Daemon(bundle) as d:
        dead = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
        assert not _frames_arrive(d.client, dead, threading.Event())
        pub = Publisher(d.input, "cam", "--rate", "60", env=d.env)
        try:
            assert _frames_arrive(d.client, pub.proc, threading.Event())  # type: ignore[arg-type]
        finally:
            pub.stop()
