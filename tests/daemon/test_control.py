"""The control channel over a real REQ socket to a daemon process, and the `onmodel ctl` client."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onmodel.daemon.cli import format_stats
from onmodel.daemon.client import ControlClient
from onmodel.daemon.config import DaemonConfig
from onmodel.daemon.control import ControlHandler
from onmodel.daemon.service import DaemonService
from onmodel.errors import RequestError, RequestTimeout
from onmodel.projector.manifold import Manifold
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
        for data, code, message in (
                (b"\xff\xfe", "bad_json", "not JSON"), (b"[1, 2]", "bad_json", "JSON object"),
                (b"[" * 10000, "bad_json", "not JSON"), (b" " * 40000, "too_large", "limit"),
                (b'{"op": 3}', "unknown_op", "string"), (b'{"op": "ping", "version": 2}', "bad_version", "version"),
                (b'{"op": "set_mode"}', "bad_argument", "needs \"mode\""),
                (b'{"op": "set_pins", "pins": 1}', "bad_argument", "pins"),
                (b'{"op": "set_smoothing", "enabled": "yes"}', "bad_argument", "true or false"),
                (b'{"op": "reload", "model": 5}', "bad_argument", "directory path"),
                (b'{"op": "frobnicate", "id": 7}', "unknown_op", "frobnicate")):
            reply = _raw_request(d.control, data)
            assert reply["ok"] is False and reply["version"] == 1, (data[:40], reply)
            assert reply["error"]["code"] == code and message in reply["error"]["message"], (data[:40], reply)
            assert set(reply["error"]) == {"code", "message", "field"}
        assert _raw_request(d.control, b'{"op": "frobnicate", "id": 7}')["id"] == 7
        assert d.ctl("ping")["ok"]
        # the former request key still works, for one release
        legacy = _raw_request(d.control, b'{"cmd": "ping", "id": "a"}')
        assert legacy["ok"] and legacy["id"] == "a" and legacy["model"]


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
            assert json.loads(_ctl(d, "send", '{"op": "mode:toggle"}').stdout)["mode"] == "blend"
            bad = _ctl(d, "pin", "noSuchShape=0.2")
            assert bad.returncode == 2 and "not an ARKit blendshape name" in bad.stderr  # refused before sending
            assert json.loads(_ctl(d, "pin", "JawOpen=0.25").stdout)["pins"] == {"jawOpen": 0.25}  # Live Link name
            stats = d.ctl("stats")
            assert format_stats(stats).startswith(f"model {stats['model']}")
        finally:
            pub.stop()


def test_ctl_without_a_daemon_says_so_in_one_line() -> None:
    out = subprocess.run([sys.executable, "-m", "onmodel.cli", "ctl", "--control", f"ipc://{short_dir()}/none",
                          "--timeout", "0.3", "ping"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "no reply from the daemon" in out.stderr and "Traceback" not in out.stderr


def test_the_control_client_raises_the_one_timeout_and_the_refusal_it_was_given(bundle: Path) -> None:
    with ControlClient(f"ipc://{short_dir()}/nobody", timeout_s=0.2) as client, pytest.raises(RequestTimeout) as err:
        client.request("ping")
    assert isinstance(err.value, TimeoutError) and "is `onmodel daemon` running?" in str(err.value)
    with Daemon(bundle) as d:
        with pytest.raises(RequestError) as refused:
            d.client.call("set_mode", mode="sideways")
        assert refused.value.code == "bad_argument" and "sideways" in refused.value.message
        assert d.client.call("ping")["ok"] is True  # the same socket still serves after a refusal


def test_one_request_never_kills_the_daemon(bundle: Path) -> None:
    """Each of these used to end the daemon: RecursionError, or a reply json.dumps could not encode."""
    with Daemon(bundle) as d:
        for data, field in ((b"[" * 10000, "not JSON"), (b"[" * 50000, "limit is"),
                            (b'{"op": "set_smoothing", "beta": Infinity}', "beta"),
                            (b'{"op": "set_smoothing", "min_cutoff": 1e999}', "min_cutoff"),
                            (b'{"op": "set_smoothing", "d_cutoff": NaN}', "d_cutoff"),
                            (b'{"op": "set_mode", "mode": "blend", "alpha": true}', "alpha"),
                            (b'{"op": "set_pins", "pins": {"jawOpen": true}}', "jawOpen")):
            reply = _raw_request(d.control, data)
            assert reply["ok"] is False and field in reply["error"]["message"], (data[:40], reply)
            assert reply["error"]["code"] != "internal"
        out = _ctl(d, "smoothing", "--beta", "inf")
        assert out.returncode == 1 and "smoothing.beta must be a finite number" in out.stderr
        got = d.ctl("get")  # the state still encodes: nothing non-finite got in
        assert got["ok"] and got["smoothing"]["beta"] == 0.05 and got["alpha"] == 1.0
        assert d.alive()


def test_smoothing_never_sends_nan(bundle: Path) -> None:
    """``--smooth --beta inf`` used to be accepted and put NaN in 119 of 120 frames; it is refused at start now."""
    d = Daemon(bundle, "--smooth", "--beta", "inf")
    out = subprocess.run(d.cmd, capture_output=True, text=True, timeout=60, env=d.env)
    assert out.returncode == 2 and "smoothing.beta must be a finite number" in out.stderr
    assert "Traceback" not in out.stderr


_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                  max_size=4), max_leaves=12)
_COMMANDS = ["ping", "get", "stats", "set_mode", "set_pins", "set_smoothing", "mode:toggle", "smoothing:toggle",
             "preset:next", "preset:prev", "preset:natural", "preset:nope", "mode:blend", "nope"]
_FIELDS = ["mode", "alpha", "pins", "enabled", "stage", "min_cutoff", "beta", "d_cutoff", "model"]


@pytest.fixture(scope="module")
def handler(bundle: Path) -> ControlHandler:
    """The control channel's handler on a real service and model (sockets not opened: the bytes go straight in)."""
    service = DaemonService(DaemonConfig(osc=[]), Manifold.load(bundle))
    return service.control


def _check_reply(data: bytes | None) -> None:
    assert data is not None
    reply = json.loads(data)  # strict JSON: Infinity or NaN would not parse in most clients
    assert isinstance(reply["ok"], bool)
    assert reply["ok"] or reply["error"]["code"] != "internal", reply
    if reply["ok"]:
        json.dumps(reply, allow_nan=False)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cmd=st.sampled_from(_COMMANDS), fields=st.dictionaries(st.sampled_from(_FIELDS), _json, max_size=4))
def test_no_request_kills_the_control_channel(handler: ControlHandler, cmd: str, fields: dict) -> None:
    _check_reply(handler.handle_bytes(json.dumps({"op": cmd, **fields}).encode()))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cmd=st.sampled_from(["set_smoothing", "set_mode", "set_pins"]),
       field=st.sampled_from(["min_cutoff", "beta", "d_cutoff", "alpha", "jawOpen"]),
       value=st.sampled_from([math.inf, -math.inf, math.nan, 1e308]) | st.floats() | st.booleans()
       | st.integers(-(2**70), 2**70))
def test_numbers_of_every_kind_are_checked(handler: ControlHandler, cmd: str, field: str, value: object) -> None:
    request: dict = {"op": cmd, field: value}
    if cmd == "set_mode":
        request["mode"] = "blend"
    if cmd == "set_pins":
        request = {"op": cmd, "pins": {field: value}}
    _check_reply(handler.handle_bytes(json.dumps(request).encode()))
    handler.handle({"op": "preset:natural"})


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300) | st.text(max_size=200).map(str.encode)
       | st.integers(1, 100_000).map(lambda n: b"[" * n) | st.integers(1, 100_000).map(lambda n: b'{"a":' * n))
def test_any_bytes_get_a_json_reply_from_the_control_channel(handler: ControlHandler, data: bytes) -> None:
    _check_reply(handler.handle_bytes(data))


def test_ctl_reload_sends_a_relative_model_directory_as_the_callers_absolute_path(tmp_path: Path,
                                                                                   monkeypatch: pytest.MonkeyPatch
                                                                                   ) -> None:
    """The daemon runs in a directory of its own: `ctl reload my-model` must mean the caller's my-model."""
    from onmodel.cli import build_parser
    from onmodel.daemon.cli import ctl_request

    monkeypatch.chdir(tmp_path)
    parser = build_parser()
    assert ctl_request(parser.parse_args(["ctl", "reload", "my-model"])) == \
        {"op": "reload", "model": str(tmp_path / "my-model")}
    assert ctl_request(parser.parse_args(["ctl", "reload"])) == {"op": "reload"}
