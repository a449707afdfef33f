"""The control channel over a real REQ socket to a daemon process, and the `onmodel ctl` client."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import zmq

from onmodel.daemon.cli import format_stats
from tests.daemon.daemon_helpers import Daemon, Publisher, short_dir, wait_for


def _raw_request(endpoint: str, data: bytes) -> dict:
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    sock.send(data)
    assert sock.poll(5000)
    reply = json.loads(sock.recv())
    sock.close()
    return reply


def _ctl(d: Daemon, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "onmodel.cli", "ctl", "--control", d.control, *args], env=d.env,
                          capture_output=True, text=True, timeout=60)


def test_malformed_requests_get_error_replies(bundle: Path) -> None:
    with Daemon(bundle) as d:
        for data, message in ((b"\xff\xfe", "not JSON"), (b"[1, 2]", "JSON object"), (b'{"cmd": 3}', "string"),
                              (b'{"cmd": "set_mode"}', "needs \"mode\""), (b'{"cmd": "set_pins", "pins": 1}', "pins"),
                              (b'{"cmd": "set_smoothing", "enabled": "yes"}', "true or false"),
                              (b'{"cmd": "reload", "model": 5}', "directory path")):
            reply = _raw_request(d.control, data)
            assert reply["ok"] is False and message in reply["error"], (data, reply)
        assert d.ctl("ping")["ok"]


def test_ctl_cli_sets_and_reports(bundle: Path) -> None:
    with Daemon(bundle) as d:
        pub = Publisher(d.input, "cam", "--rate", "100", env=d.env)
        try:
            wait_for(lambda: d.ctl("stats")["frames_out"] > 10)
            out = _ctl(d, "stats")
            assert out.returncode == 0 and "source cam:" in out.stdout and "end-to-end latency" in out.stdout
            assert _ctl(d, "mode", "blend", "--alpha", "0.4").returncode == 0
            got = json.loads(_ctl(d, "--json", "get").stdout)
            assert got["mode"] == "blend" and got["alpha"] == 0.4 and got["endpoints"]["input"] == [d.input]
            assert json.loads(_ctl(d, "pin", "jawOpen=0.2").stdout)["pins"] == {"jawOpen": 0.2}
            assert json.loads(_ctl(d, "smoothing", "--on", "--beta", "0.5").stdout)["smoothing"]["beta"] == 0.5
            assert json.loads(_ctl(d, "mode", "toggle").stdout)["mode"] == "off"
            assert json.loads(_ctl(d, "send", '{"cmd": "mode:toggle"}').stdout)["mode"] == "blend"
            bad = _ctl(d, "pin", "noSuchShape=0.2")
            assert bad.returncode == 1 and "not an ARKit blendshape name" in bad.stderr
            stats = d.ctl("stats")
            assert format_stats(stats).startswith(f"model {stats['model']}")
        finally:
            pub.stop()


def test_ctl_without_a_daemon_says_so_in_one_line() -> None:
    out = subprocess.run([sys.executable, "-m", "onmodel.cli", "ctl", "--control", f"ipc://{short_dir()}/none",
                          "--timeout", "0.3", "ping"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "no reply from the daemon" in out.stderr and "Traceback" not in out.stderr
