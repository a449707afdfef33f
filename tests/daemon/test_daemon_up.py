"""`onmodel up`'s choices: which driver, the fall-back when a webcam yields nothing, and children dying with it."""

from __future__ import annotations

import glob
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from daemon_helpers import Daemon, Publisher, child_env, short_dir, wait_for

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


def _children(pid: int) -> dict[int, str]:
    """Live child processes of ``pid`` from /proc: {pid: command line}."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out[int(stat.parent.name)] = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):
            continue  # the process ended while we looked
    return out


def _gone(pid: int) -> bool:
    """Whether ``pid`` has exited (no longer in /proc, or a zombie waiting for whoever inherited it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_children_die_with_up_when_it_is_killed(bundle: Path) -> None:
    env = child_env(short_dir())  # a private runtime dir: up's default endpoints go there
    up = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "up", "--model", str(bundle), "--driver", "replay",
                           "--no-osc", "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          env=env, text=True)
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:  # a thread, so the pipe never fills and the wait below can time out
        for line in up.stdout or ():
            lines.put(line)

    threading.Thread(target=read, daemon=True).start()
    children: dict[int, str] = {}
    try:
        seen = ""
        deadline = time.monotonic() + 60
        while "distance" not in seen:  # a status line with distances: frames went driver -> daemon -> up
            assert up.poll() is None and time.monotonic() < deadline, f"up did not serve:\n{seen}"
            try:
                seen += lines.get(timeout=1)
            except queue.Empty:
                pass
        children = _children(up.pid)
        assert sorted(" daemon " in c or " drive " in c for c in children.values()) == [True, True], children
        up.send_signal(signal.SIGKILL)
        up.wait(timeout=10)
        wait_for(lambda: all(_gone(pid) for pid in children), timeout_s=10)
    finally:
        up.kill()
        for pid in children:  # never leave a daemon behind a failed test
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
