"""The driver host: real host processes publishing to a real SUB, hot-plug, rate limit, commands, signals."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from onmodel.drivers.base import Driver, DriverFrame
from onmodel.drivers.host import Host, HostConfig, default_source_id
from onmodel.errors import DeviceError, SecurityError
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, INDEX, mask_of
from onmodel.takes import Take, write_take
from tests.drivers.helpers import HERE, ONMODEL, LogReader, Subscriber, host_env, write_plugin


@pytest.fixture
def sub():
    s = Subscriber()
    yield s
    s.close()


@pytest.fixture
def plugin_site(tmp_path):
    """Registers the file-backed test device (tests/drivers/filedevice.py) as the driver `filedevice`."""
    site = tmp_path / "site"
    write_plugin(site, "onmodel-test-filedevice", {"filedevice": "filedevice:FileDeviceDriver"})
    return site


def _plug(path: Path, value: float) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(str(value))
    tmp.replace(path)  # atomic: the driver never reads half a value


def _stop(proc: subprocess.Popen[str]) -> int:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def test_host_survives_the_device_disappearing_and_coming_back(tmp_path, plugin_site, sub):
    device = tmp_path / "device"
    proc = subprocess.Popen([ONMODEL, "drive", "filedevice", str(device), "--input", sub.endpoint, "--control", "",
                             "--source-id", "pad-1", "--retry-max", "0.3", "-v"],
                            stderr=subprocess.PIPE, text=True, env=host_env(plugin_site, HERE))
    log = LogReader(proc)
    try:
        at = log.wait_for("waiting for device", timeout=30)  # absent at start
        _plug(device, 0.25)
        at = log.wait_for("device back", after=at)
        sub.wait_for(lambda fs: any(abs(f.weights[INDEX["jawOpen"]] - 0.25) < 1e-6 for f in fs))
        device.unlink()  # unplugged
        at = log.wait_for("device lost", after=at)
        at = log.wait_for("waiting for device", after=at)
        _plug(device, 0.75)
        log.wait_for("device back", after=at)
        frames = sub.wait_for(lambda fs: abs(fs[-1].weights[INDEX["jawOpen"]] - 0.75) < 1e-6 if fs else False)
    finally:
        rc = _stop(proc)
    assert rc == 0, log.text()
    assert "host stopped" in log.text()
    assert {f.source for f in frames} == {"pad-1"}
    assert {f.mask for f in frames} == {mask_of(["jawOpen"])}
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # one sequence across the outage


def _short_take(path: Path, n: int) -> np.ndarray:
    weights = np.zeros((n, len(ARKIT_NAMES)), np.float32)
    weights[:, INDEX["jawOpen"]] = np.linspace(0, 1, n)
    write_take(path, Take(weights=weights, format="arkit"))
    return weights


def test_rate_limit_coalesces_and_publishes_the_latest_state(tmp_path, sub):
    take = tmp_path / "take.csv"
    weights = _short_take(take, 1000)
    # 1000 frames at 1000 fps under a 20 Hz limit: about 20 frames go out, each the newest state, and the last is
    # the take's last frame (the end's state is flushed).
    t0 = time.monotonic()
    proc = subprocess.run([ONMODEL, "-v", "drive", "replay", str(take), "--fps", "1000", "--max-rate", "20",
                           "--input", sub.endpoint, "--control", ""], capture_output=True, text=True, timeout=60,
                          env=host_env())
    elapsed = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    frames = sub.wait_for(lambda fs: fs and abs(fs[-1].weights[INDEX["jawOpen"]] - 1.0) < 1e-6)
    stats = proc.stderr[proc.stderr.index("HostStats"):]
    sent = int(stats.split("frames_sent=")[1].split(",")[0])
    assert int(stats.split("frames_read=")[1].split(",")[0]) == 1000
    assert int(stats.split("frames_coalesced=")[1].split(",")[0]) >= 1000 - sent - 1
    assert 10 <= sent <= elapsed * 20 + 1
    np.testing.assert_allclose(frames[-1].weights, weights[-1], atol=1e-6)
    jaw = [f.weights[INDEX["jawOpen"]] for f in frames]
    assert jaw == sorted(jaw)  # always the newest state: never an older one after a newer one
    gaps = np.diff(sub.arrivals[-len(frames):])
    assert np.median(gaps) >= 1 / 20 * 0.8  # not faster than the limit


def test_unlimited_replay_publishes_every_frame_in_order(tmp_path, sub):
    take = tmp_path / "take.csv"
    weights = _short_take(take, 100)
    proc = subprocess.Popen([ONMODEL, "drive", "replay", str(take), "--rate", "0.2", "--fps", "250",
                             "--input", sub.endpoint, "--control", "", "--source-id", "take"],
                            stderr=subprocess.PIPE, text=True, env=host_env())
    assert proc.wait(timeout=60) == 0, proc.stderr.read() if proc.stderr else ""
    last = float(weights[-1, INDEX["jawOpen"]])
    frames = sub.wait_for(lambda fs: fs and fs[-1].weights[INDEX["jawOpen"]] == last)
    # 100 frames at 50 fps: the SUB may miss the first ones while the connection forms (longer on a loaded machine),
    # never any later one
    assert len(frames) >= 50
    got = np.array([f.weights[INDEX["jawOpen"]] for f in frames])
    np.testing.assert_allclose(got, weights[-len(frames):, INDEX["jawOpen"]], atol=1e-6)
    assert [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + len(frames)))


class ScriptDriver(Driver):
    """Plays a fixed script of frames (or exceptions) then ends."""

    name = "script"
    channels = ("jawOpen", "mouthSmileLeft")

    def __init__(self, script: list[object]) -> None:
        self.script = list(script)
        self.opens = 0

    def _open(self) -> None:
        self.opens += 1

    def _read(self, timeout: float | None) -> object:
        time.sleep(0.01)
        if not self.script:
            raise EOFError
        item = self.script.pop(0)
        if isinstance(item, Exception):
            raise item
        return item


def _run_host(driver: Driver, endpoint: str, control: str | None = None, **config: object) -> Host:
    host = Host(driver, HostConfig(input_endpoint=endpoint, control_endpoint=control, source_id="t",
                                   retry_initial_s=0.01, **config))  # type: ignore[arg-type]
    thread = threading.Thread(target=host.run, args=(threading.Event(),))
    thread.start()
    thread.join(timeout=30)
    assert not thread.is_alive()
    return host


def test_state_carries_unmoved_channels_and_clips(sub):
    time.sleep(0.2)
    driver = ScriptDriver([{"jawOpen": 0.3}] * 20 + [{"mouthSmileLeft": 1.5}] * 20)
    host = _run_host(driver, sub.endpoint)
    frames = sub.wait_for(lambda fs: any(f.weights[INDEX["mouthSmileLeft"]] > 0 for f in fs))
    last = frames[-1].weights
    assert last[INDEX["jawOpen"]] == pytest.approx(0.3) and last[INDEX["mouthSmileLeft"]] == 1.0
    assert host.stats.frames_read == 40


def test_a_device_error_mid_stream_is_survived_in_process(sub):
    driver = ScriptDriver([{"jawOpen": 0.1}, DeviceError("unplugged"), {"jawOpen": 0.2}])
    host = _run_host(driver, sub.endpoint)
    assert driver.opens == 2 and host.stats.device_losses == 1 and host.stats.frames_read == 2


def test_commands_are_forwarded_as_json_to_the_control_socket(sub):
    ctx = zmq.Context.instance()
    rep = ctx.socket(zmq.REP)
    port = rep.bind_to_random_port("tcp://127.0.0.1")
    got: list[object] = []

    def serve() -> None:
        while len(got) < 2 and rep.poll(10_000):
            got.append(json.loads(rep.recv()))
            rep.send_json({"ok": True})

    server = threading.Thread(target=serve)
    server.start()
    script = [DriverFrame(values={}, commands=("mode:toggle",)), {"jawOpen": 0.5},
              DriverFrame(values={"jawOpen": 0.6}, commands=("smoothing:off",))]
    host = _run_host(ScriptDriver(script), sub.endpoint, control=f"tcp://127.0.0.1:{port}")
    server.join(timeout=15)
    rep.close(linger=0)
    assert got == [{"op": "mode:toggle"}, {"op": "smoothing:off"}]
    assert host.stats.commands_sent == 2


def test_an_absent_control_socket_loses_the_command_not_the_frames(sub):
    time.sleep(0.2)
    script = [DriverFrame(values={"jawOpen": 0.5}, commands=("mode:toggle",))] + [{"jawOpen": 0.7}] * 10
    host = _run_host(ScriptDriver(script), sub.endpoint, control="tcp://127.0.0.1:1", control_timeout_s=0.2)
    assert host.stats.frames_read == 11 and host.stats.commands_sent == 0
    sub.wait_for(lambda fs: any(abs(f.weights[INDEX["jawOpen"]] - 0.7) < 1e-6 for f in fs))


def test_the_host_publishes_through_daemon_restarts(tmp_path):
    endpoint = f"ipc://{tmp_path / 'input'}"
    take = tmp_path / "take.csv"
    _short_take(take, 100)
    proc = subprocess.Popen([ONMODEL, "-v", "drive", "replay", str(take), "--loop", "--input", endpoint,
                             "--control", ""], stderr=subprocess.PIPE, text=True, env=host_env())
    log = LogReader(proc)
    ctx = zmq.Context()
    try:
        for _ in range(2):  # the daemon starts after the driver, then restarts
            daemon = ctx.socket(zmq.SUB)
            daemon.subscribe(b"")
            daemon.bind(endpoint)
            assert daemon.poll(15_000), log.text()
            daemon.recv()
            daemon.close(linger=0)
            time.sleep(0.3)
        log.wait_for("went away")
    finally:
        rc = _stop(proc)
        ctx.term()
    assert rc == 0
    assert log.text().count("connected to daemon") >= 2


def test_curve_keys_reach_a_curve_daemon_and_a_stranger_is_refused(tmp_path):
    import zmq.auth

    keys, allowed = tmp_path / "keys", tmp_path / "allowed"
    keys.mkdir()
    allowed.mkdir()
    server_public, server_secret = zmq.auth.create_certificates(keys, "server")
    client_public, client_secret = zmq.auth.create_certificates(keys, "client")
    _, stranger_secret = zmq.auth.create_certificates(keys, "stranger")
    (allowed / "client.key").write_bytes(Path(client_public).read_bytes())
    take = tmp_path / "take.csv"
    _short_take(take, 100)
    daemon = Subscriber(curve_server=Path(server_secret), curve_clients=allowed)
    try:
        for secret, welcome in ((client_secret, True), (stranger_secret, False)):
            before = len(daemon.snapshot())
            proc = subprocess.Popen([ONMODEL, "-v", "drive", "replay", str(take), "--loop", "--input", daemon.endpoint,
                                     "--control", "", "--curve-server-key", server_public, "--curve-key", secret],
                                    stderr=subprocess.PIPE, text=True, env=host_env())
            log = LogReader(proc)
            try:
                if welcome:
                    daemon.wait_for(lambda fs, n=before: len(fs) > n + 10, timeout=30)
                else:
                    log.wait_for("refused the connection handshake", timeout=30)
                    assert len(daemon.snapshot()) == before
            finally:
                assert _stop(proc) == 0, log.text()
    finally:
        daemon.close()
    out = subprocess.run([ONMODEL, "drive", "replay", str(take), "--curve-key", client_secret], capture_output=True,
                         text=True, timeout=60, env=host_env())
    assert out.returncode == 2 and "--curve-server" in out.stderr


def _request(ctx: zmq.Context, endpoint: str, request: dict[str, object]) -> dict[str, object]:
    req = ctx.socket(zmq.REQ)
    req.connect(endpoint)
    try:
        req.send_json(request)
        assert req.poll(10_000), f"no reply to {request}"
        return req.recv_json()  # type: ignore[return-value]
    finally:
        req.close(linger=0)


def test_a_real_daemon_takes_the_frames_and_the_commands(tmp_path):
    """The whole path with the daemon process itself: replay -> host -> daemon input; a device command -> control."""
    ep = {role: f"ipc://{tmp_path / role}" for role in ("input", "output", "control")}
    daemon = subprocess.Popen([ONMODEL, "daemon", "--no-osc", "--input-endpoint", ep["input"], "--output-endpoint",
                               ep["output"], "--control-endpoint", ep["control"]], stderr=subprocess.PIPE, text=True,
                              env=host_env())
    daemon_log = LogReader(daemon)
    take = tmp_path / "take.csv"
    _short_take(take, 100)
    ctx = zmq.Context()
    driver = None
    try:
        daemon_log.wait_for("serving model", timeout=60)
        driver = subprocess.Popen([ONMODEL, "drive", "replay", str(take), "--loop", "--source-id", "take-1",
                                   "--input", ep["input"], "--control", ep["control"]],
                                  stderr=subprocess.PIPE, text=True, env=host_env())
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            stats = json.dumps(_request(ctx, ep["control"], {"op": "stats"}))
            if "take-1" in stats:
                break
            time.sleep(0.2)
        assert "take-1" in stats, daemon_log.lines
        before = _request(ctx, ep["control"], {"op": "get"})["mode"]
        host = _run_host(ScriptDriver([DriverFrame(values={}, commands=("mode:toggle",))]), ep["input"],
                         control=ep["control"])
        assert host.stats.commands_sent == 1
        after = _request(ctx, ep["control"], {"op": "get"})["mode"]
        assert before != after and "off" in (before, after)
    finally:
        for proc in (driver, daemon):
            if proc is not None:
                assert _stop(proc) == 0
        ctx.term()


def test_sigint_stops_cleanly(tmp_path, sub):
    take = tmp_path / "take.csv"
    _short_take(take, 100)
    proc = subprocess.Popen([ONMODEL, "-v", "drive", "replay", str(take), "--loop", "--input", sub.endpoint,
                             "--control", ""], stderr=subprocess.PIPE, text=True, env=host_env())
    log = LogReader(proc)
    sub.wait_for(lambda fs: len(fs) > 5, timeout=30)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=15) == 0
    assert "host stopped" in log.text() and "Traceback" not in log.text()


def test_default_source_id_fits_the_wire():
    assert default_source_id("midi", 1234) == "midi-1234"
    long = default_source_id("a-very-long-driver-name-for-a-board", 4194304)
    assert long.endswith("-4194304") and len(long.encode()) <= 32


def test_config_is_validated():
    with pytest.raises(ValueError, match="source id"):
        HostConfig(input_endpoint="ipc:///x", control_endpoint=None, source_id="x" * 40)
    with pytest.raises(ValueError, match="max rate"):
        HostConfig(input_endpoint="ipc:///x", control_endpoint=None, source_id="x", max_rate_hz=-1)


@pytest.mark.parametrize(("inp", "control"), [("tcp://10.0.0.5:5560", None), ("ipc:///x", "tcp://192.168.1.2:5562"),
                                              ("ipc://@abstract", None)])
def test_sending_off_the_machine_needs_curve(inp, control):
    """``--input`` and ``--control`` used to be connected wherever they pointed, in plaintext."""
    with pytest.raises(SecurityError, match="refusing to send frames or commands to .* in plaintext"):
        HostConfig(input_endpoint=inp, control_endpoint=control, source_id="x")
    assert HostConfig(input_endpoint="tcp://127.0.0.1:5560", control_endpoint="ipc:///c", source_id="x")


def test_bad_host_flags_are_one_line_errors(tmp_path):
    take = tmp_path / "take.csv"
    _short_take(take, 5)
    out = subprocess.run([ONMODEL, "drive", "replay", str(take), "--source-id", "x" * 40], capture_output=True,
                         text=True, timeout=60, env=host_env())
    assert out.returncode == 2 and "source id" in out.stderr and "Traceback" not in out.stderr


def test_the_pose_a_driver_gives_is_published_with_every_frame_after_it(sub):
    time.sleep(0.2)
    pose = Pose.from_euler((0.2, -0.1, 0.05), (0.1, 0.0, 0.0), (0.1, 0.0, 0.0))
    driver = ScriptDriver([{"jawOpen": 0.1}] * 10 + [DriverFrame({"jawOpen": 0.2}, pose=pose)]
                          + [{"jawOpen": 0.3}] * 10)
    _run_host(driver, sub.endpoint)
    frames = sub.wait_for(lambda fs: any(f.weights[INDEX["jawOpen"]] > 0.25 for f in fs))
    first_posed = next(i for i, f in enumerate(frames) if f.pose is not None)
    assert frames[first_posed].weights[INDEX["jawOpen"]] == pytest.approx(0.2)
    assert all(f.pose is None for f in frames[:first_posed])
    # frames after it carry the same pose: the host's state, like the weights the driver did not move
    for f in frames[first_posed:]:
        assert f.pose is not None
        np.testing.assert_allclose(f.pose.head_rotation, pose.head_rotation, atol=1e-6)


@pytest.mark.parametrize(("intent", "expected"), [("set", mask_of(["jawOpen", "mouthSmileLeft"])), ("estimated", 0),
                                                  (None, None)])
def test_the_drivers_intent_is_every_frames_set_mask(sub, intent, expected):
    """A driver that sets its channels sends them all as set, one that estimates them none; one that does not say
    sends version-2 frames (set mask unknown)."""
    time.sleep(0.2)
    driver = ScriptDriver([{"jawOpen": 0.3}] * 20)
    driver.intent = intent
    _run_host(driver, sub.endpoint)
    frames = sub.wait_for(lambda fs: len(fs) >= 5)
    assert {f.set_mask for f in frames} == {expected}


def test_a_driver_declaring_an_unknown_intent_is_refused_on_open():
    driver = ScriptDriver([])
    driver.intent = "guessed"  # type: ignore[assignment]
    with pytest.raises(ValueError, match="intent 'guessed'"):
        driver.open()
