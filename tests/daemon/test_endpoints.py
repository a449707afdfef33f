"""Endpoints: loopback-only by default; a plaintext non-loopback bind is refused with a clear message."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
import zmq
import zmq.auth

from onmodel.daemon.config import EndpointsConfig
from onmodel.daemon.endpoints import check_binds, default_endpoints, resolved
from onmodel.errors import ConfigError, SecurityError
from onmodel.net import bind_all, is_local
from onmodel.paths import default_control_endpoint, default_input_endpoint
from tests.daemon.daemon_helpers import Daemon, wait_for


@pytest.mark.parametrize("ep", ["ipc:///tmp/x", "inproc://x", "tcp://127.0.0.1:5560", "tcp://127.3.2.1:1",
                                "tcp://[::1]:5560", "tcp://localhost:5560"])
def test_local(ep: str) -> None:
    assert is_local(ep)


@pytest.mark.parametrize("ep", ["tcp://0.0.0.0:5560", "tcp://*:5560", "tcp://192.168.1.4:5560", "tcp://[::]:1",
                                "tcp://eth0:5560", "udp://127.0.0.1:5560", "ws://127.0.0.1:5560",
                                "tcp://127.0.0.1;10.0.0.1:5560", "ipc://@onmodel-input"])
def test_not_local(ep: str) -> None:
    assert not is_local(ep)


def test_defaults_are_local_and_agree_with_the_drivers_defaults() -> None:
    for role in ("input", "output", "control"):
        assert all(is_local(ep) for ep in default_endpoints(role))
    assert default_endpoints("input")[0] == default_input_endpoint()
    assert default_endpoints("control")[0] == default_control_endpoint()
    assert check_binds(EndpointsConfig()) is False


def test_plaintext_remote_bind_refused_even_with_the_flag(tmp_path: Path) -> None:
    with pytest.raises(SecurityError, match="refusing to bind tcp://0.0.0.0:5560.*--allow-remote"):
        check_binds(EndpointsConfig(output=["tcp://0.0.0.0:5560"]))
    with pytest.raises(SecurityError, match="plaintext remote bind.*CURVE"):
        check_binds(EndpointsConfig(output=["tcp://0.0.0.0:5560"], allow_remote=True))
    assert check_binds(EndpointsConfig(output=["tcp://0.0.0.0:5560"], allow_remote=True,
                                       curve_secret_key=str(tmp_path / "s.key_secret"),
                                       curve_clients_dir=str(tmp_path))) is True
    with pytest.raises(ConfigError, match="lacks a transport"):
        is_local("127.0.0.1:5560")


def test_bind_all_names_the_failing_endpoint_and_never_steals_a_live_ipc_socket(tmp_path: Path) -> None:
    ctx = zmq.Context()
    a, b = ctx.socket(zmq.PUB), ctx.socket(zmq.PUB)
    try:
        ep = f"ipc://{tmp_path}/s"
        assert bind_all(a, [ep]) == [ep]
        with pytest.raises(ConfigError, match="another process is listening"):
            bind_all(b, [ep])
        port = a.bind_to_random_port("tcp://127.0.0.1")
        with pytest.raises(ConfigError, match=f"cannot bind tcp://127.0.0.1:{port}"):
            bind_all(b, [f"tcp://127.0.0.1:{port}"])
    finally:
        a.close(0)
        b.close(0)
        ctx.term()


def test_curve_keys_with_only_local_binds_are_said_to_be_unused(tmp_path: Path,
                                                                caplog: pytest.LogCaptureFixture) -> None:
    keys = {"curve_secret_key": str(tmp_path / "s.key_secret"), "curve_clients_dir": str(tmp_path)}
    with caplog.at_level("WARNING", logger="onmodel.daemon.endpoints"):
        assert check_binds(EndpointsConfig(output=["tcp://127.0.0.1:5561"], **keys)) is False
    assert "CURVE keys given, but every bind is local" in caplog.text


def test_an_abstract_ipc_socket_is_refused_as_remote() -> None:
    """``ipc://@name`` has no file and so no permissions: any local user could connect."""
    with pytest.raises(SecurityError, match="refusing to bind ipc://@onmodel"):
        check_binds(EndpointsConfig(control=["ipc://@onmodel"]))


def test_no_tcp_port_by_default_and_loopback_ports_with_tcp() -> None:
    """Loopback TCP has no authentication: any local user could reconfigure the daemon through its control port.
    The defaults are the private runtime dir's ipc paths; TCP is an opt-in."""
    for role in ("input", "output", "control"):
        assert [ep.partition("://")[0] for ep in resolved(EndpointsConfig(), role)] == ["ipc"]
        assert resolved(EndpointsConfig(tcp=True), role)[1].startswith("tcp://127.0.0.1:")


def test_a_client_that_finds_no_tcp_port_is_told_what_the_daemon_serves(bundle: Path) -> None:
    """By default the daemon serves ipc paths only: its start-up log, `onmodel ctl endpoints` and a TCP client that
    gets no answer all say so, and how to get TCP."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there once closed
    with Daemon(bundle) as d:
        said = wait_for(lambda: next((ln for ln in d.log_text().splitlines() if "no TCP endpoints" in ln), None))
        assert "--tcp" in said and "tcp://127.0.0.1:5560, 5561 and 5562" in said
        reply = d.ctl("endpoints")
        assert reply["ok"] and reply["tcp"] is False and reply["endpoints"]["output"] == [d.output]
        ctl = [sys.executable, "-m", "onmodel.cli", "ctl"]
        out = subprocess.run([*ctl, "--control", d.control, "endpoints"], capture_output=True, text=True,
                             env=d.env, timeout=60)
        assert out.returncode == 0, out.stderr
        lines = out.stdout.splitlines()
        assert f"output   {d.output}" in lines and lines[-1].startswith("no TCP: the daemon serves TCP only when "
                                                                         "started with --tcp")
        out = subprocess.run([*ctl, "--control", f"tcp://127.0.0.1:{port}", "--timeout", "0.5", "ping"],
                             capture_output=True, text=True, env=d.env, timeout=60)
        assert out.returncode != 0 and "Traceback" not in out.stderr
        assert "started with --tcp" in out.stderr and "`onmodel ctl endpoints`" in out.stderr, out.stderr
