"""Rehearsing the frame path before a steady input's next frame (``prewarm``): it changes no output and no state, and
it runs only while arrivals are steady."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np
import pytest
import zmq

from onmodel.daemon import service as service_module
from onmodel.daemon.cadence import INTERVALS, LEAD_NS, MAX_PERIOD_NS, MIN_PERIOD_NS, Cadence
from onmodel.daemon.config import DaemonConfig, EndpointsConfig, MergeConfig, SmoothingConfig
from onmodel.daemon.service import AWAIT_FRAME_MS, DaemonService
from onmodel.projector.manifold import Manifold
from onmodel.schema import N_CHANNELS, mask_of
from onmodel.subscriber import FrameSubscriber
from onmodel.wire import RawFrame
from tests.daemon.daemon_helpers import Daemon, Publisher, short_dir, wait_for

PERIOD_NS = 20_000_000  # the frames' spacing on the test's clock
#: A rehearsal comes this long after its frame: past the moment a stale source is forgotten, or a returning one's ramp
#: ends, which fall between two frames (EASE_S is not a multiple of the period), so a rehearsal that did either early
#: would show.
REHEARSE_AFTER_NS = 18_000_000
EASE_S = 0.105


# --- the prediction
def _fed(gaps_ms: list[float], start_ns: int = 10**12) -> Cadence:
    c = Cadence()
    t = start_ns
    c.arrived(t)
    for gap in gaps_ms:
        t += int(gap * 1e6)
        c.arrived(t)
    return c


def test_a_steady_rate_is_due_one_period_after_the_last_frame_less_the_lead() -> None:
    c = _fed([16.7, 16.6, 16.8, 16.7, 16.6, 16.7, 16.9, 16.5])
    last = 10**12 + int(sum([16.7, 16.6, 16.8, 16.7, 16.6, 16.7, 16.9, 16.5]) * 1e6)
    assert c.period_ns() == 16_700_000
    assert c.due_ns() == last + 16_700_000 - LEAD_NS
    c.rehearsed()
    assert c.due_ns() is None  # once per expected frame


def test_one_late_or_early_frame_keeps_the_cadence() -> None:
    for gaps in ([16.7] * 6 + [30.0, 3.4], [16.7] * 7 + [30.0], [16.7] * 7 + [9.0], [16.7, 30.0, 3.4] + [16.7] * 5):
        assert _fed(gaps).period_ns() == 16_700_000, gaps


def test_too_few_irregular_too_fast_or_too_slow_arrivals_are_not_rehearsed() -> None:
    assert _fed([16.7] * (INTERVALS - 1)).due_ns() is None
    assert _fed([16.7] * 4 + [30.0, 3.4, 30.0, 3.4]).due_ns() is None  # two late frames break the cadence
    assert _fed([16.7] * 6 + [8.0, 8.0]).due_ns() is None  # as do two frames early
    assert _fed([5.0, 50.0] * 4).due_ns() is None
    assert _fed([MIN_PERIOD_NS / 1e6 * 0.9] * INTERVALS).due_ns() is None
    assert _fed([MAX_PERIOD_NS / 1e6 * 1.1] * INTERVALS).due_ns() is None
    assert _fed([MIN_PERIOD_NS / 1e6] * INTERVALS).due_ns() is not None


# --- no effect on outputs or state: two services fed the same frames, one rehearsing between every two of them
@contextmanager
def _service(bundle: Path, prewarm: bool, smoothing: SmoothingConfig) -> Iterator[tuple[DaemonService, zmq.Socket,
                                                                                       FrameSubscriber]]:
    d = short_dir()
    config = DaemonConfig(osc=[], prewarm=prewarm, smoothing=smoothing,
                          merge=MergeConfig(stale_timeout_s=0.1, ease_s=EASE_S, ease_in_s=EASE_S),
                          endpoints=EndpointsConfig(input=[f"ipc://{d}/in"], output=[f"ipc://{d}/out"],
                                                    control=[f"ipc://{d}/ctl"]))
    service = DaemonService(config, Manifold.load(bundle))
    service.open()
    pub: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.PUB)
    pub.connect(f"ipc://{d}/in")
    sub = FrameSubscriber(f"ipc://{d}/out")
    try:
        yield service, pub, sub
    finally:
        pub.close(linger=0)
        sub.close()
        service.close()


def _deliver(service: DaemonService, pub: zmq.Socket, msg: bytes, now: int) -> None:
    """Send ``msg`` to the service's input, wait until it arrived, then run one tick at ``now`` (one message a tick:
    what a drain finds is then the same for both services, however the machine schedules the sockets)."""
    pub.send(msg)
    deadline = time.monotonic() + 30
    while not service._sockets["input"].poll(10):
        assert time.monotonic() < deadline, "the frame never reached the service's input"
    service._tick(now)


def _sent(service: DaemonService, sub: FrameSubscriber) -> tuple[object, ...]:
    """The corrected frame the service's last tick sent, as the subscriber received it: the fields the input
    decides (not the times), the arrays as bytes."""
    while True:
        frame = sub.next(timeout_s=30)
        assert frame is not None, "the subscriber received nothing"
        if frame.seq == service._seq:
            return (frame.seq, frame.raw.tobytes(), frame.corrected.tobytes(), frame.distance_raw.tobytes(),
                    frame.distance_corrected.tobytes(), frame.mask, frame.set_mask, int(frame.mode), frame.alpha)


def _comparable(service: DaemonService, now: int) -> dict[str, object]:
    """What the service knows and reports, less what depends on the wall clock."""
    counters = service.counters.report(now)
    for key in ("latency_processing", "latency_end_to_end", "rate_out_hz"):
        counters.pop(key)
    euro = service.filter._euro
    sources = {name: (s.values.tobytes(), s.mask, s.priority, s.t_last_ns, s.last_seq, s.lost, s.superseded,
                      s.returned_ns, s.pose, s.set_mask, s.rate.total) for name, s in service.merger._sources.items()}
    return {"counters": counters, "sources": sources, "report": service.merger.report(now),
            "forgotten": dict(service.merger.forgotten),
            "seq": service._seq, "frames_in": service.received.total,
            "euro": None if euro is None else (None if euro._x is None else euro._x.tolist(),
                                               None if euro._dx is None else euro._dx.tolist(), euro._t)}


def _sequence(n: int) -> list[bytes]:
    """The messages, one a tick: a camera's full face (random, some values out of [0, 1], so clamped), and a studio
    slider that stops after a while (stale, eased out, forgotten) and comes back (ramps in)."""
    rng = np.random.default_rng(7)
    jaw = mask_of(["jawOpen"])
    out = []
    for i in range(n):
        out.append(RawFrame("cam", i, rng.uniform(-0.1, 1.1, N_CHANNELS).astype(np.float32), set_mask=0).to_bytes())
        if i < 10 or i >= 30:
            out.append(RawFrame("studio", i, np.full(N_CHANNELS, 0.6, np.float32), mask=jaw, set_mask=jaw).to_bytes())
    return out


PROBE = RawFrame("probe", 0, np.zeros(N_CHANNELS, np.float32), mask=mask_of(["browInnerUp"])).to_bytes()


def _settled(service: DaemonService, pub: zmq.Socket, sub: FrameSubscriber, now: int) -> None:
    """Probe frames until the subscriber sees output: the publisher's connection and the subscriber's subscription
    have both reached the service (ZeroMQ drops what a PUB sends before either)."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        pub.send(PROBE)
        if service._sockets["input"].poll(10):
            service._tick(now)
            if sub.next(timeout_s=0.01) is not None:
                return
    raise AssertionError("no frame went through the service within 30 s")


@pytest.mark.parametrize("stage", [None, "before", "after"])
def test_rehearsals_change_no_output_and_no_state(bundle: Path, stage: str | None) -> None:
    smoothing = SmoothingConfig() if stage is None else SmoothingConfig(enabled=True, stage=stage, beta=0.5)
    with ExitStack() as stack:
        on, off = (stack.enter_context(_service(bundle, prewarm, smoothing)) for prewarm in (True, False))
        t0 = time.time_ns()
        for service, pub, sub in (on, off):
            _settled(service, pub, sub, t0)
        while on[0]._seq != off[0]._seq:  # the same number of probes to both, so both start from the same state
            service, pub, _ = min((on, off), key=lambda s: s[0]._seq)
            _deliver(service, pub, PROBE, t0)
        got: list[list[tuple[object, ...]]] = [[], []]
        for i, msg in enumerate(_sequence(60)):
            now = t0 + (i + 1) * PERIOD_NS
            for k, (service, pub, sub) in enumerate((on, off)):
                _deliver(service, pub, msg, now)
                got[k].append(_sent(service, sub))
            before = _comparable(on[0], now)
            on[0]._rehearse(now + REHEARSE_AFTER_NS)
            assert _comparable(on[0], now) == before
            assert before == _comparable(off[0], now)
        assert got[0] == got[1]  # bit for bit (the distances' unused slots are NaN: compared as bytes)
        assert on[0].merger.forgotten["sources"] >= 1  # the studio source went stale and was forgotten meanwhile
        assert on[0].counters.clamped_frames > 0


# --- the wait for the expected frame: naps on the input's descriptor, a rehearsal after each that brought nothing
def _counting_rehearsals(service: DaemonService, monkeypatch: pytest.MonkeyPatch) -> tuple[list[int], threading.Event]:
    """Each rehearsal the service runs from now on appends its time to the list returned; the event is set after the
    first."""
    times: list[int] = []
    rehearsed = threading.Event()
    rehearse = service._rehearse

    def counted(now: int) -> None:
        times.append(now)
        rehearse(now)
        rehearsed.set()

    monkeypatch.setattr(service, "_rehearse", counted)
    return times, rehearsed


def test_a_wait_that_brings_no_frame_rehearses_after_each_nap_and_sends_nothing(bundle: Path,
                                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    with _service(bundle, True, SmoothingConfig()) as (service, pub, sub):
        t0 = time.time_ns()
        _settled(service, pub, sub, t0)
        before, seq = _comparable(service, t0), service._seq
        rehearsals, _ = _counting_rehearsals(service, monkeypatch)
        t_wait = time.monotonic_ns()
        service._await_frame(service._sockets["input"])
        waited = time.monotonic_ns() - t_wait
        assert waited >= AWAIT_FRAME_MS * 1_000_000  # the whole wait, then back to the loop
        # a rehearsal after each nap, naps of NAP_S at most: however the machine slows the naps, several fit
        assert len(rehearsals) >= 2, rehearsals
        assert service._seq == seq and sub.next(timeout_s=0.05) is None
        assert _comparable(service, t0) == before


def test_a_frame_already_waiting_is_served_at_once(bundle: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with _service(bundle, True, SmoothingConfig()) as (service, pub, sub):
        t0 = time.time_ns()
        _settled(service, pub, sub, t0)
        rehearsals, _ = _counting_rehearsals(service, monkeypatch)
        pub.send(_sequence(1)[0])
        deadline = time.monotonic() + 30
        while not service._sockets["input"].poll(10):  # arrived; the poll leaves the descriptor unarmed
            assert time.monotonic() < deadline, "the frame never reached the service's input"
        service._await_frame(service._sockets["input"])
        assert rehearsals == []
        assert _sent(service, sub)[0] == service._seq


def test_a_frame_that_comes_during_the_wait_ends_it_and_is_served(bundle: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(service_module, "AWAIT_FRAME_MS", 60_000)  # only the frame can end the wait in time
    with _service(bundle, True, SmoothingConfig()) as (service, pub, sub):
        t0 = time.time_ns()
        _settled(service, pub, sub, t0)
        rehearsals, rehearsed = _counting_rehearsals(service, monkeypatch)
        seq = service._seq
        sender = threading.Thread(target=lambda: rehearsed.wait(30) and pub.send(_sequence(1)[0]))
        sender.start()  # the frame goes out once the wait has napped and rehearsed: it must wake a nap
        t_wait = time.monotonic()
        service._await_frame(service._sockets["input"])
        sender.join()
        assert time.monotonic() - t_wait < 30, "the frame did not end the wait"
        assert rehearsals and service._seq == seq + 1
        assert _sent(service, sub)[0] == service._seq


# --- the running daemon: rehearsals at a steady rate, none for an irregular or idle input
def _prewarmed(d: Daemon) -> int:
    return int(d.ctl("stats")["prewarmed"])


def test_a_steady_source_is_rehearsed_once_per_frame_at_most_and_an_idle_one_not(bundle: Path) -> None:
    with Daemon(bundle) as d, FrameSubscriber(d.output) as sub:
        seqs: set[int] = set()

        def warm() -> bool:  # reading the output meanwhile, so the subscriber's queue never fills
            while (frame := sub.next(timeout_s=0)) is not None:
                seqs.add(frame.seq)
            return _prewarmed(d) >= 10

        pub = Publisher(d.input, "cam", "--rate", "60")
        try:  # a loaded machine may jitter the publisher past the cadence's tolerance for a while: wait on state
            wait_for(warm, timeout_s=90)
        finally:
            sent = pub.stop()
        while (frame := sub.next(timeout_s=0.2)) is not None or len(d.ctl("stats")["sources"]) > 0:
            if frame is not None:
                seqs.add(frame.seq)
        stats = d.ctl("stats")  # the source eased out and was forgotten: the daemon is idle
        assert stats["prewarmed"] >= 10, stats
        assert stats["prewarmed"] <= stats["frames_in"] == sent  # at most one per frame, every frame taken in
        assert stats["forgotten_sources"]["lost"] == 0 and set(stats["drops"]) <= {"superseded"}
        assert seqs == set(range(1, stats["frames_out"] + 1))  # every corrected frame reached the subscriber
        time.sleep(0.5)  # thirty expected frames that never come
        assert _prewarmed(d) == stats["prewarmed"]


def test_an_irregular_source_is_not_rehearsed(bundle: Path) -> None:
    with Daemon(bundle) as d, FrameSubscriber(d.output) as sub:
        pub: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.PUB)
        pub.connect(d.input)
        face = np.full(N_CHANNELS, 0.3, np.float32)
        try:
            wait_for(lambda: pub.send(RawFrame("cam", 0, face).to_bytes()) or sub.next(timeout_s=0.2))
            for seq in range(1, 61):  # 5 and 50 ms apart in turn: no period to predict
                pub.send(RawFrame("cam", seq, face).to_bytes())
                time.sleep(0.005 if seq % 2 else 0.05)
            wait_for(lambda: d.ctl("stats")["frames_in"] >= 40, timeout_s=30)
            assert _prewarmed(d) == 0
        finally:
            pub.close(linger=0)


def test_no_prewarm_turns_it_off(bundle: Path) -> None:
    with Daemon(bundle, "--no-prewarm") as d:
        pub = Publisher(d.input, "cam", "--rate", "60")
        try:
            wait_for(lambda: d.ctl("stats")["frames_out"] >= 60, timeout_s=60)
        finally:
            pub.stop()
        assert _prewarmed(d) == 0
