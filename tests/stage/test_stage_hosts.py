"""Performers, a stage and an engine on separate hosts (network namespaces joined by a bridge), CURVE on every TCP hop.

Three performer hosts replay takes into their daemons on the stage host; the engine host receives Live Link
(decoded by pylivelinkface) and VMC (oscpy) and subscribes to each daemon over ZeroMQ. Captures on the cables check
that nothing of a face crosses a ZeroMQ hop in plaintext; a stranger without trusted keys is refused; a performer's
clock ten seconds ahead changes no figure; a performer's cable pulled for five seconds leaves the others untouched.
"""

from __future__ import annotations

import base64
import json
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onmodel.wire import MAGIC
from tests.stage.netns import unavailable
from tests.stage.rig import (
    EASE_IN_S,
    EASE_S,
    FPS,
    PERFORMERS,
    PY,
    STALE_S,
    Rig,
    engine_frames,
    matched_rows,
    source_counts,
    start_stage,
    takes,
    wait_until,
)

REASON = unavailable()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    rig = start_stage(tmp_path_factory.mktemp("stage"))
    try:
        yield rig
    finally:
        rig.hosts.close()


def _finish(rig: Rig, drivers: list[Any], probe: Any, probe_out: Path) -> dict[str, Any]:
    for proc in drivers:
        assert proc.wait(120) == 0
    assert probe.wait(120) == 0
    return json.loads(probe_out.read_text())


def _stop(proc: Any) -> None:
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0


def _counts(rig: Rig, performer: str, source: str, before: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The daemon's stats and ``source``'s counts (:func:`source_counts`): this source, and no other."""
    s = rig.stats(performer)
    counts = source_counts(s, source, before)
    assert source in s["sources"] or (counts["sources"] >= 1 and not s["sources"]), (s["sources"], counts)
    return s, counts


def _every_frame_reached(frames: list[list[Any]], take: np.ndarray, src: dict[str, Any]) -> list[int]:
    """The take rows the engine got, checked: in order, none twice, and every frame the daemon received and used
    is there (``superseded`` ones were merged into a newer one). The first rows a driver sends before its CURVE
    handshake completes go nowhere (a PUB drops what no subscriber asked for yet): at most half a second of them."""
    rows = [r for r in matched_rows(frames, take) if r >= 0]
    assert rows == sorted(rows) and len(set(rows)) == len(rows), "frames out of order or repeated"
    assert src["frames_in"] >= len(take) - FPS / 2 and src["lost"] == 0, src
    assert len(rows) + src["superseded"] == src["frames_in"], (len(rows), src)
    return rows


def test_three_performers_reach_the_engine_encrypted_each_as_its_own_face(rig: Rig) -> None:
    n = 240
    plays = takes(rig, "three", n)
    before = {p: rig.stats(p) for p in PERFORMERS}
    cap_alice, cap_alice_out = rig.capture("alice", "cap-alice")
    cap_engine, cap_engine_out = rig.capture("engine", "cap-engine")  # before the engine connects: its greetings
    probe, probe_out = rig.probe("three")
    drivers = [rig.driver(p, plays[p][0], f"{p}-cam") for p in PERFORMERS]
    stranger = rig.hosts.start("stranger", [
        PY, str(Path(__file__).with_name("stranger.py")),
        "--input", rig.endpoint("alice", "input"), "--output", rig.endpoint("alice", "output"),
        "--server-key", str(rig.hosts.home("stage") / "config/onmodel/keys/stage.key"), "--seconds", "3"],
        stdout=-1)
    record = _finish(rig, drivers, probe, probe_out)
    stranger_out, _ = stranger.communicate(timeout=60)
    _stop(cap_alice)
    _stop(cap_engine)
    stats = {}
    for p in PERFORMERS:
        s, src = _counts(rig, p, f"{p}-cam", before[p])  # nobody else's frames, the stranger's neither
        stats[p] = s
        frames = engine_frames(record, p)
        assert {f[2] for f in frames} == {p}
        rows = _every_frame_reached(frames, plays[p][1], src)
        corrected = {np.asarray(f[8], np.float32).tobytes() for f in frames}
        # the neutral face (every performer's at the end, eased out) is nobody's: the same model gives the same one
        others = {np.asarray(f[8], np.float32).tobytes() for q in PERFORMERS if q != p
                  for f in engine_frames(record, q) if any(f[7])}
        live = record["livelink"][p]  # the subject named after the performer, decoded by pylivelinkface
        assert len(live) >= len(rows)
        for _, values in live:
            face = np.asarray(values, np.float32).tobytes()
            assert face in corrected and face not in others  # its own face, nobody else's
        vmc = record["vmc"][p]  # its own VMC port
        assert len(vmc) >= len(rows)
        assert all(np.asarray(v, np.float32).tobytes() in corrected for _, v in vmc)
    assert set(record["livelink"]) == set(PERFORMERS)

    # the stranger: refused at the handshake, counted by the daemon, nothing decoded or received
    tried = json.loads(stranger_out)
    assert tried["sent"] > 0 and tried["succeeded"] == 0 and tried["refused"] >= 1, tried
    assert tried["received"] == {"keyed": 0, "plain": 0}, tried
    assert stats["alice"]["curve_refused"] >= 2, stats["alice"]  # its PUB and its keyed SUB at least
    assert set(stats["alice"]["drops"]) <= {"superseded"}, stats["alice"]["drops"]  # nothing of it decoded

    # the cables: every ZeroMQ stream is CURVE, and no face crosses one in plaintext
    secrets_ = [MAGIC, b"alice-cam", b"eyeBlinkLeft", b"jawOpen", plays["alice"][1][5].tobytes()[:16]]
    for cap in (cap_alice_out, cap_engine_out):
        seen = json.loads(cap.read_text())
        flows = {k: base64.b64decode(v) for k, v in seen["tcp"].items()}
        zmq_flows = {k: v for k, v in flows.items() if any(f":{port}" in k for port in _zmq_ports(rig))}
        assert sum(len(v) for v in zmq_flows.values()) > n * 50, (cap, list(flows))
        for flow, data in zmq_flows.items():
            assert not any(s in data for s in secrets_), f"plaintext on {flow} in {cap.name}"
            greetings = _mechanisms(data)
            assert set(greetings) <= {b"CURVE"}, (flow, greetings)
        assert any(_mechanisms(v) == [b"CURVE"] for v in zmq_flows.values())
    engine_udp = json.loads(cap_engine_out.read_text())["udp"]
    # the capture saw the engine's UDP too: Live Link and VMC, plaintext by nature (docs/stage.md says so)
    assert engine_udp.get("11111", 0) > n and all(engine_udp.get(str(39540 + i), 0) > n / 2 for i in range(3))


def _zmq_ports(rig: Rig) -> list[int]:
    return [rig.port(p, role) for p in PERFORMERS for role in ("input", "output", "control")]


def _mechanisms(data: bytes) -> list[bytes]:
    """The security mechanism of the ZMTP 3 greeting a stream opens with (one per direction of a connection)."""
    if len(data) >= 32 and data[0] == 0xFF and data[9] == 0x7F:
        return [data[12:32].rstrip(b"\0")]
    return []


def test_a_clock_ten_seconds_ahead_drops_nothing_and_the_figures_stay_true(rig: Rig) -> None:
    n = int(FPS * 8)
    plays = takes(rig, "skew", n)
    before = {p: rig.stats(p) for p in PERFORMERS}
    probe, probe_out = rig.probe("skew")
    drivers = [rig.driver(p, plays[p][0], f"{p}-skew", *(["--clock-offset", "10"] if p == "bob" else []))
               for p in PERFORMERS]
    live: dict[str, dict[str, Any]] = {}  # each daemon's stats mid-take, once its estimate has 2 s of frames

    def settled() -> bool:
        for p in set(PERFORMERS) - set(live):
            s = rig.stats(p)
            if s["sources"].get(f"{p}-skew", {}).get("frames_in", 0) >= 2 * FPS:
                live[p] = s
        return len(live) == len(PERFORMERS)

    wait_until(settled, 60, "two seconds of every performer's frames", lambda: "\n".join(
        [str(live), rig.hosts.log("stage.log")[-3000:]] + [rig.hosts.log(f"driver-{p}-skew.log") for p in PERFORMERS]))
    record = _finish(rig, drivers, probe, probe_out)
    for p in PERFORMERS:
        s, src = _counts(rig, p, f"{p}-skew", before[p])
        assert s["bad_timestamps"] == 0, s
        _every_frame_reached(engine_frames(record, p), plays[p][1], src)  # nothing wrongly dropped
        offset = live[p]["sources"][f"{p}-skew"]["clock_offset_ms"]
        if p == "bob":
            # the latency figures' error is exactly how far the estimate is from the true 10 s: under 1 ms
            assert 10_000 - 1 < offset <= 10_000, offset
        else:
            assert offset == 0.0
        for f in engine_frames(record, p):
            if matched_rows([f], plays[p][1])[0] >= 0:
                t_recv, t_capture, t_in = f[0], f[3], f[4]
                assert t_capture <= t_in <= t_recv  # stamps on one clock: captured before received, never after
                assert t_recv - t_capture < 5 * 10**9  # not ten seconds off


def test_a_pulled_cable_eases_that_performer_only_and_it_ramps_back_within_a_second(rig: Rig) -> None:
    n = int(FPS * 11)
    plays = takes(rig, "cut", n)
    before = {p: rig.stats(p) for p in PERFORMERS}
    probe, probe_out = rig.probe("cut", idle_s=2.5)
    drivers = [rig.driver(p, plays[p][0], f"{p}-cut") for p in PERFORMERS]
    t_cut, t_back = rig.pull_cable("alice", "alice-cut", 5.0)
    record = _finish(rig, drivers, probe, probe_out)

    for p in ("bob", "carol"):  # the others: not a frame lost
        _, src = _counts(rig, p, f"{p}-cut", before[p])
        _every_frame_reached(engine_frames(record, p), plays[p][1], src)
    frames = engine_frames(record, "alice")
    rows = matched_rows(frames, plays["alice"][1])
    live_before = [f for f, r in zip(frames, rows, strict=True) if r >= 0 and f[0] < t_cut + 10**9]
    back = [f for f in frames if f[0] > t_back and f[6]]  # its source again (a mask), ramping in from neutral
    assert live_before and back, "alice never came back"
    reconnect_s = (back[0][0] - t_back) / 1e9
    assert reconnect_s <= 1.0, reconnect_s
    ramp = np.array([f[7] for f in back[:int(EASE_IN_S * FPS)]])
    assert ramp[0].max() <= 0.35 and np.abs(np.diff(ramp, axis=0)).max() <= 0.35, ramp.max(axis=1)  # no jump
    # during the outage the face holds for the stale timeout, then eases to neutral at the output rate, smoothly
    last_live = max(f[0] for f in live_before)
    outage = [f for f in frames if last_live < f[0] < back[0][0]]
    assert outage, "nothing was sent while alice was away: a frozen face"
    gaps = np.diff([last_live] + [f[0] for f in outage]) / 1e9
    # (the ease runs at 60 Hz; a loaded machine may hold a frame back, never for a quarter of a second)
    assert gaps[0] <= STALE_S + 0.35 and (gaps[1:] <= 0.25).all(), gaps
    raw = np.array([f[7] for f in outage])
    steps = np.abs(np.diff(raw, axis=0)).max(axis=1)
    # a ramp, no jump: each step as large as the time between the daemon's frames allows (a late tick steps further)
    allowed = raw.max() * np.diff([f[5] for f in outage]) / 1e9 / EASE_S * 1.5 + 5e-3
    assert (steps <= allowed).all(), (steps, allowed)
    assert not raw[-1].any() and outage[-1][6] == 0  # ends neutral: nothing drives the face
    seen = [r for r in rows if r >= 0]
    assert seen == sorted(seen) and n - len(seen) >= 4 * FPS  # the outage's frames are gone, not replayed late
