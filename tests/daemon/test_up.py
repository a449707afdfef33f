"""`onmodel up`'s choices: which driver, the fall-back when a webcam yields nothing, and children dying with it."""

from __future__ import annotations

import errno
import glob
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from onmodel.cli import build_parser
from onmodel.daemon.config import DEFAULT_CONTROL_PORT, DEFAULT_INPUT_PORT, DEFAULT_OUTPUT_PORT
from onmodel.daemon.endpoints import default_endpoints
from onmodel.daemon.up import _frames_arrive, choose_driver, connect_to, daemon_argv, plan_endpoints
from onmodel.paths import bundled_takes
from tests.daemon.daemon_helpers import UP, Daemon, Publisher, RunningUp, child_env, short_dir, wait_for


def test_choose_driver() -> None:
    assert choose_driver("webcam", None) == ["webcam"]
    replay = choose_driver("replay", None)
    assert replay[:2] == ["replay", str(bundled_takes()[0])] and "--loop" in replay and "--noise" in replay
    assert choose_driver("replay", "take.csv")[1] == "take.csv"
    assert choose_driver("auto", None)[0] == ("webcam" if glob.glob("/dev/video*") else "replay")


def test_plan_endpoints_defaults_config_flags_and_tcp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """What up has the daemon bind, worked out without binding anything (the defaults are checked, not bound)."""
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    ipc = {role: f"ipc://{tmp_path}/onmodel/{role}" for role in ("input", "output", "control")}
    ports = {"input": DEFAULT_INPUT_PORT, "output": DEFAULT_OUTPUT_PORT, "control": DEFAULT_CONTROL_PORT}
    defaults = plan_endpoints(None, {})
    assert defaults == {role: [ep] for role, ep in ipc.items()}  # private ipc paths only: no port anyone can reach
    assert defaults == {role: default_endpoints(role) for role in ports}  # unchanged: the daemon's own defaults
    with_tcp = {role: [ipc[role], f"tcp://127.0.0.1:{port}"] for role, port in ports.items()}
    assert plan_endpoints(None, {}, tcp=True) == with_tcp
    config = tmp_path / "d.toml"
    config.write_text('[endpoints]\ninput = ["tcp://127.0.0.1:7000"]\noutput = ["ipc:///tmp/o"]\n')
    plan = plan_endpoints(str(config), {"output": ["tcp://127.0.0.1:*"], "control": None})
    assert plan == {"input": ["tcp://127.0.0.1:7000"], "output": ["tcp://127.0.0.1:*"], "control": [ipc["control"]]}
    config.write_text("[endpoints]\ntcp = true\n")
    assert plan_endpoints(str(config), {}) == with_tcp


def test_connect_to_prefers_ipc_then_a_fixed_port() -> None:
    assert connect_to(["tcp://127.0.0.1:5560", "ipc:///run/x"]) == "ipc:///run/x"
    assert connect_to(["tcp://127.0.0.1:*", "tcp://127.0.0.1:7000"]) == "tcp://127.0.0.1:7000"
    assert connect_to(["tcp://127.0.0.1:*"]) is None and connect_to(["tcp://127.0.0.1:0"]) is None
    assert connect_to([]) is None


def _up(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*UP, *args], env=env, capture_output=True, text=True, timeout=120)


def test_up_serves_while_another_program_holds_the_default_input_port(bundle: Path) -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        holder.bind(("127.0.0.1", DEFAULT_INPUT_PORT))
    except OSError as err:
        holder.close()
        if err.errno != errno.EADDRINUSE:
            raise
        pytest.skip(f"127.0.0.1:{DEFAULT_INPUT_PORT} is already held by another program (a user's daemon?)")
    holder.listen()  # listening: ZeroMQ's SO_REUSEADDR cannot share the port
    sock_dir = short_dir()
    env = child_env(sock_dir)
    try:
        # --tcp fails on the held port (the daemon binds TCP first, so nothing else was bound), naming it.
        refused = _up("--model", str(bundle), "--duration", "1", "--tcp", env=env)
        assert refused.returncode == 2, refused.stdout + refused.stderr
        assert f"tcp://127.0.0.1:{DEFAULT_INPUT_PORT}" in refused.stderr
        # Ephemeral ports for input and output (up connects where the daemon says it bound), ipc control.
        up = RunningUp("--model", str(bundle), "--input-endpoint", "tcp://127.0.0.1:*", "--output-endpoint",
                       "tcp://127.0.0.1:*", "--control-endpoint", f"ipc://{sock_dir}/ctl", env=env)
        try:
            up.until_serving()
            out = up.stop()
        finally:
            up.proc.kill()
    finally:
        holder.close()
    assert up.proc.returncode == 0, out
    lines = out.strip().splitlines()
    assert lines[0].startswith("onmodel up: daemon ready")
    assert any(line.startswith("in ") and "distance" in line for line in lines[1:-1]), out
    assert lines[-1].startswith("onmodel up: stopped") and "frames seen" in lines[-1], out


def test_up_refuses_a_control_endpoint_it_cannot_reach_first() -> None:
    result = _up("--control-endpoint", "tcp://127.0.0.1:*", "--duration", "1", env=child_env(short_dir()))
    assert result.returncode == 2 and "fixed port" in result.stderr and "Traceback" not in result.stderr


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
    env = child_env(short_dir())  # a private runtime dir for up's ipc paths (the default: no fixed port)
    running = RunningUp("--model", str(bundle), env=env)
    up = running.proc
    children: dict[int, str] = {}
    try:
        running.until_serving()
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


def test_the_daemon_argv_binds_exactly_the_plan_and_parses_as_a_daemon_command() -> None:
    args = build_parser().parse_args(["up", "--model", "/m", "--osc", "127.0.0.1:9000", "--config", "d.toml"])
    plan = {"input": ["ipc:///r/in", "tcp://127.0.0.1:5560"], "output": ["ipc:///r/out"], "control": ["ipc:///r/c"]}
    argv = daemon_argv(args, plan)
    daemon = build_parser().parse_args(argv)
    assert daemon.command == "daemon" and daemon.quiet == 1
    assert (daemon.input, daemon.output, daemon.control) == (plan["input"], plan["output"], plan["control"])
    assert daemon.model == "/m" and daemon.osc == ["127.0.0.1:9000"] and daemon.config == "d.toml"
    assert "--no-osc" in daemon_argv(build_parser().parse_args(["up", "--no-osc"]), plan)
