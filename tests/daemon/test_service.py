"""The daemon as a real process on real sockets: drivers in, ZeroMQ and OSC out, control, faults, signals."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer
from zmq.utils.monitor import recv_monitor_message

from onmodel.daemon.config import DaemonConfig, EndpointsConfig
from onmodel.daemon.service import DaemonService
from onmodel.errors import ConfigError, RequestTimeout
from onmodel.projector.bundle import RegionSpec, save_bundle
from onmodel.projector.manifold import Manifold
from onmodel.schema import ARKIT_NAMES, DEFAULT_REGIONS, INDEX, mask_of
from onmodel.subscriber import FrameSubscriber
from onmodel.takes import read_take
from onmodel.wire import RAW_BYTES, Mode, RawFrame
from tests.daemon.daemon_helpers import Daemon, Publisher, RunningUp, short_dir, wait_for
from tests.zmtp_raw import FLAG_MORE, RawPeer, frame, rss_bytes

TAKE = sorted((Path(__file__).resolve().parents[2] / "onmodel" / "data" / "corpus" / "livelinkface-rom")
              .glob("*.csv"))[0]


def _frames(sub: FrameSubscriber, n: int, timeout_s: float = 10.0) -> list:
    out = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        f = sub.next(timeout_s=0.2)
        if f is not None:
            out.append(f)
    return out


def _fresh(sub: FrameSubscriber):
    """The first frame sent after now (the subscriber's queue is emptied first)."""
    while sub.next(timeout_s=0) is not None:
        pass
    f = sub.next(timeout_s=5.0)
    assert f is not None
    return f


class OscCatcher:
    """A real python-osc UDP server on a free loopback port, collecting VMC bundles as whole faces.

    One thread handles the packets in arrival order: a server thread per packet would interleave two frames' values.
    """

    def __init__(self) -> None:
        self.vals: dict[str, float] = {}
        self.faces: list[dict[str, float]] = []
        self.compact: list[tuple[float, ...]] = []
        self._lock = threading.Lock()
        d = Dispatcher()
        d.map("/VMC/Ext/Blend/Val", self._val)
        d.map("/VMC/Ext/Blend/Apply", self._apply)
        d.map("/onmodel/face", lambda addr, *args: self.compact.append(args))
        self.server = BlockingOSCUDPServer(("127.0.0.1", 0), d)
        self.port = self.server.server_address[1]
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()

    def _val(self, addr: str, name: str, value: float) -> None:
        with self._lock:
            self.vals[name] = value

    def _apply(self, addr: str) -> None:
        with self._lock:
            self.faces.append(self.vals)
            self.vals = {}

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def test_replay_driver_to_subscriber_and_vmc(bundle: Path) -> None:
    """The real replay driver -> the daemon -> a ZeroMQ subscriber and a python-osc server receiving VMC."""
    osc = OscCatcher()
    try:
        with Daemon(bundle, osc=f"127.0.0.1:{osc.port}") as d, FrameSubscriber(d.output) as sub:
            time.sleep(0.3)  # the subscription reaches the daemon's PUB
            driver = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "drive", "replay", str(TAKE), "--rate",
                                       "4", "--input", d.input, "--control", d.control, "--source-id", "take"],
                                      env=d.env, stderr=subprocess.DEVNULL)
            try:
                frames = _frames(sub, 40)
                wait_for(lambda: len(osc.faces) >= 40)
                # while the driver still runs: the daemon forgets a source soon after it goes quiet
                stats = d.ctl("stats")
            finally:
                driver.terminate()
                driver.wait(10)
            assert len(frames) == 40
            manifold = Manifold.load(bundle)
            take = read_take(TAKE).weights
            for f in frames:
                assert f.source == "face" and f.mode == Mode.PROJECT and f.n_regions == 2
                assert f.mask == (1 << 52) - 1
                assert f.t_capture_ns <= f.t_in_ns <= f.t_out_ns
                # the raw face is a frame of the take, and the corrected one its projection
                assert np.min(np.abs(take - f.raw).max(axis=1)) < 1e-6
                expected, d_raw, d_corr = manifold.project_with_distance(f.raw)
                np.testing.assert_allclose(f.corrected, expected, atol=1e-6)
                np.testing.assert_allclose(f.distance_raw[:2], d_raw, atol=1e-5)
            assert [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + 40))
        corrected = {tuple(np.round(f.corrected, 5)) for f in frames}
        for face in osc.faces[-30:]:
            assert list(face) == list(ARKIT_NAMES)  # every shape, by its name, in the bundles before Apply
        # the catcher may have joined mid-stream, so its first face can lack the shapes sent before it listened
        matched = [face for face in osc.faces if set(face) >= set(ARKIT_NAMES)
                   and tuple(np.round(np.array([face[n] for n in ARKIT_NAMES], np.float32), 5)) in corrected]
        assert len(matched) >= 35  # the VMC values are the corrected frames' values
        assert not osc.compact  # /onmodel/face is off by default: a VMC receiver does not expect it
        assert stats["sources"]["take"]["frames_in"] >= 40 and stats["osc_errors"] == 0
    finally:
        osc.close()


def test_two_partial_sources_merge_by_priority(bundle: Path) -> None:
    top = ("browInnerUp", "eyeBlinkLeft", "eyeBlinkRight")
    with Daemon(bundle, "--mode", "off", "--priority", "pad=5") as d, FrameSubscriber(d.output) as sub:
        time.sleep(0.3)
        cam = Publisher(d.input, "cam", "--channels", "all", "--pattern", "const", "--value", "0.2", "--rate", "200",
                        env=d.env)
        pad = Publisher(d.input, "pad", "--channels", ",".join(top), "--pattern", "const", "--value", "0.9",
                        "--rate", "200", env=d.env)
        try:
            wait_for(lambda: len(d.ctl("stats")["sources"]) == 2)
            face = _fresh(sub).corrected
        finally:
            cam.stop()
            pad.stop()
        pad_idx = [INDEX[n] for n in top]
        rest = [i for i in range(52) if i not in pad_idx]
        np.testing.assert_allclose(face[pad_idx], 0.9, atol=1e-6)  # the higher-priority partial source wins
        np.testing.assert_allclose(face[rest], 0.2, atol=1e-6)  # the other channels are the full source's
        stats = d.ctl("stats")
        assert stats["sources"]["pad"]["channels"] == 3 and stats["sources"]["cam"]["channels"] == 52


def test_mode_switches_over_control(bundle: Path) -> None:
    with Daemon(bundle) as d, FrameSubscriber(d.output) as sub:
        time.sleep(0.3)
        pub = Publisher(d.input, "cam", "--rate", "200", env=d.env)
        try:
            f = _frames(sub, 1)[0]
            assert f.mode == Mode.PROJECT and not np.allclose(f.corrected, f.raw)
            assert d.ctl("set_mode", mode="off")["mode"] == "off"
            f = _next_with_mode(sub, Mode.OFF)
            np.testing.assert_array_equal(f.corrected, f.raw)
            reply = d.ctl("set_mode", mode="blend", alpha=0.25)
            assert reply["ok"] and reply["alpha"] == 0.25
            f = _next_with_mode(sub, Mode.BLEND)
            projected = Manifold.load(d.cmd[d.cmd.index("--model") + 1]).project(f.raw)
            np.testing.assert_allclose(f.corrected, 0.75 * f.raw + 0.25 * projected, atol=1e-5)
            assert f.alpha == pytest.approx(0.25)
            assert d.ctl("set_pins", pins={"jawOpen": 0.7})["pins"] == {"jawOpen": 0.7}
            d.ctl("set_mode", mode="pinned")
            f = _next_with_mode(sub, Mode.PINNED)
            assert f.corrected[INDEX["jawOpen"]] == pytest.approx(0.7, abs=1e-4)
            assert d.ctl("mode:toggle")["mode"] == "off"  # a device command, as the driver host forwards it
            assert d.ctl("mode:toggle")["mode"] == "pinned"
            bad = d.ctl("set_mode", mode="sideways")
            assert not bad["ok"] and "mode must be one of" in bad["error"]["message"]
            assert not d.ctl("set_pins", pins={"noSuchShape": 0.1})["ok"]
            assert not d.ctl("frobnicate")["ok"]
            smooth = d.ctl("set_smoothing", enabled=True, min_cutoff=2.0)
            assert smooth["smoothing"]["enabled"] and smooth["smoothing"]["min_cutoff"] == 2.0
            assert _frames(sub, 5)  # still serving after every refusal
        finally:
            pub.stop()


def _next_with_mode(sub: FrameSubscriber, mode: Mode):
    for _ in range(200):
        f = sub.next(timeout_s=2.0)
        assert f is not None
        if f.mode == mode:
            return f
    raise AssertionError(f"no frame in mode {mode!r}")


_valid = RawFrame("fuzz", 0, np.full(52, 0.5, np.float32)).to_bytes()


@st.composite
def _malformed(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["garbage", "mutate", "truncate", "extend"]))
    if kind == "garbage":
        return draw(st.binary(min_size=0, max_size=2048))
    if kind == "mutate":
        data = bytearray(_valid)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, RAW_BYTES - 1))] = draw(st.integers(0, 255))
        return bytes(data)
    if kind == "truncate":
        return _valid[: draw(st.integers(0, RAW_BYTES - 1))]
    return _valid + draw(st.binary(min_size=1, max_size=4096))


def test_fuzzed_malformed_frames_leave_the_daemon_serving(bundle: Path) -> None:
    with Daemon(bundle) as d, FrameSubscriber(d.output) as sub:
        ctx = zmq.Context.instance()
        pub = ctx.socket(zmq.PUB)
        pub.connect(d.input)
        time.sleep(0.4)
        sent = [0]

        @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(_malformed())
        def send(data: bytes) -> None:
            pub.send(data)
            sent[0] += 1

        send()
        # multipart messages, NaN and out-of-range values, a source id that is not UTF-8
        pub.send_multipart([_valid, _valid])
        nan = np.frombuffer(_valid, np.uint8).copy()
        nan[-4:] = np.frombuffer(np.float32(np.nan).tobytes(), np.uint8)
        pub.send(nan.tobytes())
        pub.send(RawFrame("loud", 0, np.full(52, 0.5, np.float32)).to_bytes()[:-4] + np.float32(7.0).tobytes())
        stats = wait_for(lambda: (s := d.ctl("stats"))["frames_in"] >= sent[0] + 3 and s)
        assert d.alive()
        drops = stats["drops"]
        assert drops.get("multipart") == 1 and drops.get("non_finite", 0) >= 1
        assert sum(drops.values()) >= 100
        assert {"bad_magic", "bad_size"} <= set(drops)
        assert stats["clamped_frames"] >= 1  # finite but out of range: clamped, the frame kept
        # and it still serves a good driver
        good = Publisher(d.input, "good", "--rate", "100", env=d.env)
        try:
            f = _frames(sub, 3)
            assert len(f) == 3 and all(np.all((x.raw >= 0) & (x.raw <= 1)) for x in f)
        finally:
            good.stop()
        pub.close()


def test_overload_keeps_latency_bounded_and_counts_drops(bundle: Path) -> None:
    def latency_ms(n: int) -> float:
        samples = []
        for _ in range(n):
            f = _fresh(sub)
            samples.append((time.time_ns() - f.t_capture_ns) / 1e6)
        return float(np.median(samples))

    with Daemon(bundle, "--osc", "127.0.0.1:9") as d, FrameSubscriber(d.output) as sub:
        time.sleep(0.3)
        floods = [Publisher(d.input, f"flood{i}", "--rate", "0", env=d.env) for i in range(3)]
        try:
            time.sleep(1.0)
            early = latency_ms(20)
            time.sleep(3.0)
            late = latency_ms(20)
            stats = d.ctl("stats")
        finally:
            for p in floods:
                p.stop()
        assert stats["drops"].get("superseded", 0) > 0  # latest wins: older frames counted, not hidden
        # exact accounting, even when a source stalled by load went stale and was forgotten in between
        superseded = sum(s["superseded"] for s in stats["sources"].values()) + stats["forgotten_sources"]["superseded"]
        assert superseded == stats["drops"]["superseded"]
        assert stats["frames_out"] < stats["frames_in"] / 5
        # Bounded: latency does not grow with the length of the flood (unbounded queueing would add seconds in 3 s).
        # Only the limit stretches on a loaded machine, where the subscriber itself may wait a few hundred ms for a
        # core; the figure itself is benchmarks/daemon_overload.py's.
        assert late < early + 1500.0, (early, late)
        assert d.alive()


def test_kill_9_of_a_driver_harms_nobody_else(bundle: Path) -> None:
    with Daemon(bundle, "--stale-timeout", "0.3", "--stale-policy", "ease", "--ease", "0.2") as d, \
            FrameSubscriber(d.output) as sub:
        time.sleep(0.3)
        steady = Publisher(d.input, "steady", "--channels", "jawOpen", "--pattern", "const", "--value", "0.6",
                           "--rate", "100", env=d.env)
        victim = Publisher(d.input, "victim", "--channels", "browInnerUp", "--pattern", "const", "--value", "0.8",
                           "--rate", "100", env=d.env)
        try:
            wait_for(lambda: len(d.ctl("stats")["sources"]) == 2)
            d.ctl("set_mode", mode="off")
            time.sleep(0.1)
            victim.kill()
            # the killed source eases to neutral and is forgotten; the other keeps flowing
            wait_for(lambda: "victim" not in d.ctl("stats")["sources"], timeout_s=5)
            f = _fresh(sub)
            assert f.corrected[INDEX["browInnerUp"]] == 0.0
            assert f.corrected[INDEX["jawOpen"]] == pytest.approx(0.6)
            assert f.mask == mask_of(["jawOpen"])
            assert d.ctl("stats")["sources"]["steady"]["rate_hz"] > 20
        finally:
            steady.stop()


def test_stale_source_holds_when_configured(bundle: Path) -> None:
    with Daemon(bundle, "--mode", "off", "--stale-timeout", "0.2", "--stale-policy", "hold") as d:
        pub = Publisher(d.input, "pad", "--channels", "jawOpen", "--pattern", "const", "--value", "0.4",
                        "--count", "20", "--rate", "100", env=d.env)
        pub.wait()
        time.sleep(0.5)
        src = d.ctl("stats")["sources"]["pad"]
        assert src["stale"] and src["frames_in"] == 20


def test_sigterm_stops_cleanly_and_a_restart_serves_within_a_second(bundle: Path) -> None:
    d = Daemon(bundle).start()
    ipc = [Path(e[len("ipc://"):]) for e in (d.input, d.output, d.control)]
    assert all(p.exists() for p in ipc)
    assert d.terminate() == 0
    assert "stopping" in d.log_text() and "Traceback" not in d.log_text()
    assert not any(p.exists() for p in ipc)  # sockets closed, files removed
    # kill -9 leaves stale socket files: a restart (what systemd does) binds over them and serves again
    d2 = Daemon(bundle, sock_dir=d.dir).start()
    assert d2.proc is not None
    d2.proc.kill()
    d2.proc.wait()
    assert all(p.exists() for p in ipc)
    started = time.monotonic()
    d3 = Daemon(bundle, sock_dir=d.dir).start()
    try:
        assert d3.ctl("ping")["ok"]
        # a second daemon on the same live endpoints is refused, not allowed to steal them
        clash = subprocess.run(d3.cmd, env=d3.env, capture_output=True, text=True, timeout=60)
        assert clash.returncode == 2 and "already running" in clash.stderr
    finally:
        assert d3.terminate() == 0
    assert time.monotonic() - started < 30  # generous: interpreter start-up on a loaded machine


def test_sighup_and_control_reload_drop_no_frame(bundle: Path, other_bundle: Path) -> None:
    with Daemon(bundle, "--stale-policy", "hold") as d, FrameSubscriber(d.output) as sub:
        time.sleep(0.3)
        before = d.ctl("ping")["model"]
        pub = Publisher(d.input, "cam", "--rate", "50", "--count", "150", env=d.env)
        time.sleep(0.5)
        reply = d.ctl("reload", model=str(other_bundle))
        assert reply["ok"] and reply["previous"] == before and reply["model"] != before
        assert d.proc is not None
        d.proc.send_signal(signal.SIGHUP)  # reloads the configured model again
        sent = pub.wait()
        stats = wait_for(lambda: (s := d.ctl("stats"))["frames_in"] == 150 and s)
        frames = _frames(sub, stats["frames_out"], timeout_s=20)
        # every frame that came in went out; the only loss allowed is latest-wins when the shared machine delays the
        # loop past one 20 ms input period (counted as superseded), never a frame dropped or lost to the reloads
        superseded = stats["drops"].pop("superseded", 0)
        assert sent == 150 and stats["drops"] == {} and superseded <= 30
        assert stats["frames_out"] + superseded == 150 and len(frames) == stats["frames_out"]
        assert "model reloaded" in d.log_text()
        bad = d.ctl("reload", model="/nonexistent/model")
        assert not bad["ok"] and bad["error"]["code"] == "reload_failed"
        assert d.ctl("ping")["model"] in (before, reply["model"])


def test_records_live_link_csv_as_it_goes(bundle: Path, tmp_path: Path) -> None:
    out, raw = tmp_path / "corrected.csv", tmp_path / "raw.csv"
    with Daemon(bundle, "--record", str(out), "--record-raw", str(raw)) as d:
        pub = Publisher(d.input, "cam", "--rate", "100", "--count", "50", env=d.env)
        pub.wait()
        stats = wait_for(lambda: (s := d.ctl("stats"))["frames_in"] == 50 and s)
        n = stats["frames_out"]  # 50 unless the loaded machine made latest-wins supersede one
        assert n + stats["drops"].get("superseded", 0) == 50
        # flushed per frame: readable while the daemon still runs
        assert read_take(out).n_frames == n
        assert d.proc is not None
        os.kill(d.proc.pid, signal.SIGKILL)  # a crash loses nothing already written
        d.proc.wait()
    corrected, recorded_raw = read_take(out), read_take(raw)
    assert corrected.format == "livelink" and corrected.n_frames == n and recorded_raw.n_frames == n
    assert not np.allclose(corrected.weights, recorded_raw.weights)


def test_control_starts_and_stops_a_recording_with_timecodes(bundle: Path, tmp_path: Path) -> None:
    out = tmp_path / "take.csv"
    with Daemon(bundle) as d:
        refused = d.ctl("record_start", path="relative.csv")
        assert refused["error"]["field"] == "path" and "absolute path" in refused["error"]["message"]
        assert d.ctl("record_stop")["error"]["code"] == "not_recording"
        assert d.ctl("record_start", path=str(out))["record"] == str(out)
        assert d.ctl("record_start", path=str(tmp_path / "b.csv"))["error"]["code"] == "busy"
        Publisher(d.input, "cam", "--rate", "100", "--count", "40", env=d.env).wait()
        n = wait_for(lambda: (s := d.ctl("stats"))["frames_in"] == 40 and s)["frames_out"]
        stopped = d.ctl("record_stop")
        assert stopped["ok"] and stopped["record"] == str(out) and stopped["frames"] == n
        again = d.ctl("record_start", path=str(out))  # a recording is never written over
        assert not again["ok"] and "cannot record there" in again["error"]["message"]
        assert d.ctl("get")["model_path"] == str(bundle.resolve())
    take = read_take(out)
    assert take.n_frames == n and take.format == "livelink" and take.timecodes is not None
    assert all(len(tc.split(":")) == 4 for tc in take.timecodes) and take.timecodes == sorted(take.timecodes)


def test_plaintext_non_loopback_bind_is_refused(bundle: Path) -> None:
    d = Daemon(bundle, "--input-endpoint", "tcp://0.0.0.0:0")
    result = subprocess.run(d.cmd, env=d.env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "refusing to bind tcp://0.0.0.0:0" in result.stderr and "--allow-remote" in result.stderr
    assert "Traceback" not in result.stderr
    result = subprocess.run(d.cmd + ["--allow-remote"], env=d.env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "refusing plaintext remote bind" in result.stderr


def test_curve_remote_bind_serves_only_keyed_clients(bundle: Path, tmp_path: Path) -> None:
    import zmq.auth

    keys = tmp_path / "keys"
    clients = tmp_path / "clients"
    keys.mkdir()
    clients.mkdir()
    server_public_file, server_secret_file = zmq.auth.create_certificates(keys, "server")
    client_public_file, client_secret_file = zmq.auth.create_certificates(keys, "client")
    (clients / "client.key").write_bytes(Path(client_public_file).read_bytes())
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.bind("tcp://127.0.0.1:*")
    port = int(sock.getsockopt_string(zmq.LAST_ENDPOINT).rsplit(":", 1)[1])
    sock.close()
    ctl = f"tcp://0.0.0.0:{port}"
    d = Daemon(bundle, "--control-endpoint", ctl, "--allow-remote", "--curve-secret-key", str(server_secret_file),
               "--curve-clients", str(clients))
    server_public, _ = zmq.auth.load_certificate(server_public_file)
    client_public, client_secret = zmq.auth.load_certificate(client_secret_file)
    ctx = zmq.Context.instance()

    def ask(keyed: bool) -> bool:
        req = ctx.socket(zmq.REQ)
        req.setsockopt(zmq.LINGER, 0)
        if keyed:
            req.curve_serverkey, req.curve_publickey, req.curve_secretkey = server_public, client_public, client_secret
        req.connect(f"tcp://127.0.0.1:{port}")
        req.send_json({"op": "ping"})
        answered = bool(req.poll(1000))
        req.close()
        return answered

    proc = subprocess.Popen(d.cmd, env=d.env, stderr=subprocess.DEVNULL)  # every socket is CURVE: no plain ping
    try:
        wait_for(lambda: ask(keyed=True), timeout_s=30)
        assert not ask(keyed=False)
    finally:
        proc.terminate()
        assert proc.wait(15) == 0


def test_daemon_never_imports_torch() -> None:
    code = ("import sys; import onmodel.daemon.service, onmodel.daemon.cli, onmodel.daemon.up; "
            "import onmodel.cli; onmodel.cli.build_parser(); "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "assert 'GPy' not in sys.modules and 'pyrender' not in sys.modules")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                            env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    assert result.returncode == 0, result.stderr


def test_up_runs_bounded_on_the_bundled_model_with_the_replay_driver() -> None:
    runtime = short_dir()
    env = dict(os.environ, XDG_RUNTIME_DIR=str(runtime), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    # the defaults: the private runtime dir's ipc paths only, never the fixed ports a user's daemon may hold
    up = RunningUp(env=env)
    try:
        up.until_serving()
    finally:
        out = up.stop()
    assert up.proc.returncode == 0, out
    lines = out.strip().splitlines()
    assert lines[0].startswith("onmodel up: daemon ready")
    assert any(line.startswith("in ") and "distance" in line and "latency" in line for line in lines[1:-1])
    final = lines[-1]
    assert final.startswith("onmodel up: stopped") and "frames in" in final and "distance to the manifold" in final
    assert not any(p.name in ("input", "output", "control") for p in (runtime / "onmodel").iterdir())


def test_unknown_source_flood_is_capped(bundle: Path) -> None:
    with Daemon(bundle, "--max-sources", "4", "--stale-policy", "hold") as d:
        ctx = zmq.Context.instance()
        pub = ctx.socket(zmq.PUB)
        pub.connect(d.input)
        time.sleep(0.4)
        for i in range(500):
            pub.send(RawFrame(f"intruder-{i}", 0, np.full(52, 0.1, np.float32)).to_bytes())
        stats = wait_for(lambda: (s := d.ctl("stats"))["frames_in"] >= 500 and s)
        assert len(stats["sources"]) == 4  # tracked sources never exceed the cap
        assert stats["drops"]["source_cap"] == 496
        assert "source_cap" in d.log_text() and d.log_text().count("dropped input (source_cap)") < 20  # rate-limited
        pub.close()


def test_an_out_of_range_hwm_is_a_clear_error_and_the_daemon_exits(bundle: Path, tmp_path: Path) -> None:
    """It used to print a traceback and then never exit: the socket whose setsockopt failed kept the context alive."""
    config = tmp_path / "hwm.toml"
    config.write_text("[endpoints]\ninput_hwm = 3000000000\n")
    d = Daemon(bundle, "--config", str(config))
    out = subprocess.run(d.cmd, capture_output=True, text=True, timeout=60, env=d.env)
    assert out.returncode == 2 and "endpoints.input_hwm must be an integer in [1, 2147483647]" in out.stderr
    assert "Traceback" not in out.stderr


def test_a_refused_socket_option_closes_the_socket(bundle: Path) -> None:
    """Past the config's checks (a service built in code), libzmq's own refusal must still let close() finish."""
    config = DaemonConfig(osc=[], endpoints=EndpointsConfig(input=[f"ipc://{short_dir()}/in"],
                                                            output=[f"ipc://{short_dir()}/out"],
                                                            control=[f"ipc://{short_dir()}/ctl"]))
    service = DaemonService(config, Manifold.load(bundle))
    service.config.endpoints.input_hwm = 3_000_000_000
    closed = threading.Event()

    def attempt() -> None:
        with pytest.raises(ConfigError, match="socket option refused"):
            service.open()
        closed.set()

    thread = threading.Thread(target=attempt, daemon=True)
    thread.start()
    thread.join(20)
    assert closed.is_set(), "open() did not return: a socket was left open and the context never terminated"


def _with_schema(frame: bytes, schema: int) -> bytes:
    return frame[:6] + schema.to_bytes(2, "little") + frame[8:]


def _with_nan(frame: bytes) -> bytes:
    return frame[:-4] + np.float32(np.nan).tobytes()


def test_every_bad_frame_is_counted_as_what_it_is(bundle: Path) -> None:
    """Decoded before deduplicated: 100 bad-schema frames of one source used to count as 2 bad_schema + 98
    superseded, and a valid frame followed by a NaN frame of the same source was thrown away with it."""
    with Daemon(bundle) as d:
        pub = zmq.Context.instance().socket(zmq.PUB)
        pub.connect(d.input)
        time.sleep(0.4)
        for i in range(100):
            pub.send(_with_schema(RawFrame("drv", i, np.full(52, 0.2, np.float32)).to_bytes(), 7))
        for i in range(50):
            good = RawFrame("drv", 100 + i, np.full(52, 0.3, np.float32)).to_bytes()
            pub.send(good)
            pub.send(_with_nan(RawFrame("drv", 100 + i, np.full(52, 0.3, np.float32)).to_bytes()))
        stats = wait_for(lambda: (s := d.ctl("stats"))["frames_in"] >= 200 and s)
        pub.close()
    drops = stats["drops"]
    assert drops.get("bad_schema") == 100 and drops.get("non_finite") == 50, drops
    src = stats["sources"]["drv"]
    assert src["frames_in"] == 50  # every valid frame reached the merger, used or superseded by a later valid one
    assert drops.get("superseded", 0) == src["superseded"]


def test_a_known_source_is_never_displaced_by_unknown_ones(bundle: Path) -> None:
    """Invalid frames over 1,000 ids, and valid ones from 1,000 new ids, used to take the tick's source slots first:
    an already-known source fell from 57 to 21 frames/s accepted."""
    with Daemon(bundle, "--max-sources", "8", "--stale-policy", "hold") as d:
        legit = Publisher(d.input, "legit", "--rate", "200", env=d.env)
        wait_for(lambda: "legit" in d.ctl("stats")["sources"])
        pub = zmq.Context.instance().socket(zmq.PUB)
        pub.setsockopt(zmq.SNDHWM, 100_000)
        pub.connect(d.input)
        time.sleep(0.4)
        frames = [RawFrame(f"intruder-{i}", 0, np.full(52, 0.1, np.float32)).to_bytes() for i in range(1000)]
        flood = [_with_schema(f, 9) for f in frames] + frames
        end = time.monotonic() + 2.0
        sent = 0
        while time.monotonic() < end:
            for f in flood[sent % 2000: sent % 2000 + 200]:
                pub.send(f)
            sent += 200
        time.sleep(0.3)  # the last of the flood drained, legit's frames after it arrived
        stats = d.ctl("stats")
        legit.stop()
        pub.close()
    assert stats["drops"].get("bad_schema", 0) > 1000 and stats["drops"].get("source_cap", 0) > 100, stats["drops"]
    legit_stats = stats["sources"]["legit"]
    # none of the known source's frames was dropped for a slot (a seq gap): any it lost, it lost in transport
    assert legit_stats["lost"] <= 0.02 * legit_stats["frames_in"], legit_stats
    assert len(stats["sources"]) <= 8


def test_a_model_with_more_regions_than_the_wire_carries_is_a_clear_error(tmp_path: Path) -> None:
    """A five-region bundle given to ``onmodel daemon --model`` used to end in a ValueError traceback."""
    rng = np.random.default_rng(0)
    names = [n for n in ARKIT_NAMES if n not in DEFAULT_REGIONS["gaze"]]
    specs, weights = [], {}
    for k, channels in enumerate(np.array_split(np.array(names), 5)):
        spec = RegionSpec(name=f"r{k}", channels=tuple(channels.tolist()), hidden=(4, 2, 4))
        sizes = (len(channels), 4, 2, 4, len(channels))
        specs.append(spec)
        weights[spec.name] = [(rng.normal(0, 0.5, (a, b)), np.zeros(b))
                              for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    model = save_bundle(tmp_path / "five", specs, weights, passthrough=DEFAULT_REGIONS["gaze"], corpus=[],
                        training={}, metrics={})
    d = Daemon(model)
    out = subprocess.run(d.cmd, capture_output=True, text=True, timeout=60, env=d.env)
    assert out.returncode == 2 and "has 5 regions; the wire carries at most 4" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr


def test_reload_of_a_fifo_or_dev_zero_fails_fast_and_the_old_model_keeps_serving(bundle: Path, tmp_path: Path) -> None:
    """A manifest.json that is a FIFO, or weights linked to /dev/zero, used to block the control channel for ever."""
    fifo_dir, zero_dir = tmp_path / "fifo", tmp_path / "zero"
    fifo_dir.mkdir()
    os.mkfifo(fifo_dir / "manifest.json")
    shutil.copytree(bundle, zero_dir)
    (zero_dir / "weights.npz").unlink()
    (zero_dir / "weights.npz").symlink_to("/dev/zero")
    with Daemon(bundle) as d, FrameSubscriber(d.output) as sub:
        before = d.ctl("ping")["model"]
        pub = Publisher(d.input, "cam", "--rate", "100", env=d.env)
        try:
            for bad in (fifo_dir, zero_dir):
                t0 = time.monotonic()
                reply = d.ctl("reload", model=str(bad))
                err = reply["error"]
                assert not reply["ok"] and "not a regular file" in err["message"] and before in err["message"]
                assert time.monotonic() - t0 < 5.0
            assert d.ctl("ping")["model"] == before
            assert len(_frames(sub, 5)) == 5  # still serving
        finally:
            pub.stop()


def _stats_if_reachable(d: Daemon) -> dict | None:
    """Stats, or None when the request was lost (a control connection reset by the daemon is one such loss)."""
    try:
        return d.client.request("stats", timeout_s=1.0)
    except RequestTimeout:
        return None


@pytest.mark.parametrize(("role", "socket_type"), [("input", "PUB"), ("control", "REQ")])
def test_an_endless_multipart_message_cannot_grow_the_daemon(bundle: Path, role: str, socket_type: str) -> None:
    """Raw ZMTP: parts each under the 64 KiB limit, the last one never sent. libzmq holds them all before the daemon
    sees any; this used to grow the daemon by 600 MiB in 3 s on either socket, counted nowhere, never given back.
    The streaming peer's connection alone is dropped: a subscriber connected all along keeps its connection."""
    with Daemon(bundle) as d, zmq.Context() as ctx, ctx.socket(zmq.SUB) as bystander:
        assert d.proc is not None
        events = bystander.get_monitor_socket(zmq.EVENT_CONNECTED | zmq.EVENT_DISCONNECTED)
        bystander.connect(d.output)
        assert events.poll(10_000) and recv_monitor_message(events)["event"] == zmq.EVENT_CONNECTED
        start = rss_bytes(d.proc.pid)
        peak, sent = start, 0
        part = frame(b"x" * 60_000, FLAG_MORE) * 16
        with RawPeer(d.input if role == "input" else d.control, socket_type) as peer:
            while sent < 600 << 20 and peer.send(part):
                sent += len(part)
                peak = max(peak, rss_bytes(d.proc.pid))
        wait_for(lambda: (s := _stats_if_reachable(d)) and s["peers_dropped"] >= 1)  # counted, and answering
        assert d.ctl("stats")["socket_resets"] == 0
        assert not events.poll(0), "the bystander's connection was dropped too"
        bystander.disable_monitor()
        events.close(linger=0)
        time.sleep(0.5)
        after = rss_bytes(d.proc.pid)
        # cut off before it had sent everything, holding the budget (64 MiB) plus what the peer streamed before the
        # next check: 10 ms idle, but a busy machine can hold that check back for a few hundred ms, so that limit
        # stretches (the old code kept all 600 MiB)
        assert sent < 600 << 20, "the streaming peer was never cut off"
        assert peak - start < 400 << 20, f"grew {(peak - start) >> 20} MiB while {sent >> 20} MiB were sent"
        assert after - start < 80 << 20, f"{(after - start) >> 20} MiB not given back"
        with FrameSubscriber(d.output) as sub:  # and it serves again: drivers and subscribers reconnected
            pub = Publisher(d.input, "cam", "--rate", "100", env=d.env)
            try:
                assert len(_frames(sub, 3)) == 3
            finally:
                pub.stop()


def test_the_set_mask_travels_from_the_sources_through_the_merge_into_the_corrected_frame(bundle: Path) -> None:
    """A studio slider set over a camera's estimated face: the corrected frame says jawOpen was held as set; a source
    that says nothing of intent (a version-2 frame) alone leaves it unknown."""
    jaw = mask_of(["jawOpen"])
    with Daemon(bundle) as d, FrameSubscriber(d.output) as sub:
        pub = zmq.Context.instance().socket(zmq.PUB)
        pub.connect(d.input)
        try:
            wait_for(lambda: _sent_and_seen(pub, sub, RawFrame("cam", 1, np.full(52, 0.2, np.float32)), None))
            for seq in range(2, 200):
                pub.send(RawFrame("cam", seq, np.full(52, 0.2, np.float32), set_mask=0).to_bytes())
                pub.send(RawFrame("studio", seq, np.full(52, 0.62, np.float32), mask=jaw, set_mask=jaw).to_bytes())
                frame = sub.next(timeout_s=1.0)
                if frame is not None and frame.set_mask == jaw:
                    break
            else:
                raise AssertionError("no corrected frame carried the studio's set jawOpen")
            assert frame.raw[INDEX["jawOpen"]] == pytest.approx(0.62)
            assert set(d.ctl("stats")["drops"]) <= {"superseded"}
        finally:
            pub.close()


def _sent_and_seen(pub: zmq.Socket, sub: FrameSubscriber, frame: RawFrame, set_mask: int | None) -> bool:
    """Send ``frame``; True once a corrected frame with ``set_mask`` comes back."""
    pub.send(frame.to_bytes())
    got = sub.next(timeout_s=0.2)
    return got is not None and got.set_mask == set_mask and got.raw[0] == pytest.approx(frame.weights[0])
