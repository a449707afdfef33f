"""Stats helpers: rates over a sliding window, latency percentiles, and the rate-limited drop log."""

from __future__ import annotations

import logging

import pytest

from onmodel.daemon.stats import DaemonStats, LatencyWindow, NaturalShare, RateMeter
from onmodel.logs import RateLimitedLog

S = 10**9


def test_rate_meter_tracks_the_recent_rate_and_falls_to_zero_when_silent() -> None:
    r = RateMeter(window_s=2.0)
    for i in range(600):  # 60 Hz for 10 s
        r.add(1, i * S // 60)
    assert r.rate(10 * S) == pytest.approx(60, rel=0.05) and r.total == 600
    for i in range(100):  # then 10 Hz
        r.add(1, 10 * S + i * S // 10)
    assert r.rate(20 * S) == pytest.approx(10, rel=0.15)
    assert r.rate(40 * S) == 0.0


def test_latency_window_keeps_the_last_n() -> None:
    w = LatencyWindow(size=100)
    assert w.summary() == {"n": 0}
    for v in range(1000):
        w.add(v * 1000)  # ns
    s = w.summary()
    assert s["n"] == 100 and s["max_us"] == 999.0 and 940 <= s["p50_us"] <= 960


def test_rate_limited_log_holds_back_repeats(caplog: pytest.LogCaptureFixture) -> None:
    log = RateLimitedLog(logging.getLogger("onmodel.daemon.service"), "dropped input", interval_s=1.0)
    with caplog.at_level(logging.WARNING, logger="onmodel.daemon.service"):
        for i in range(100):
            log.warn("bad_magic", "bad magic", i * S // 100)  # 100 in one second
        log.warn("bad_magic", "bad magic", 2 * S)
        log.warn("bad_size", "bad size", 2 * S)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3 and "+99 more like it" in lines[1] and "bad_size" in lines[2]


def test_report_counts_queue_depth() -> None:
    s = DaemonStats()
    s.drained(3)
    s.drained(1)
    r = s.report(0)
    assert r["queue_depth"] == 1 and r["queue_depth_max"] == 3


def test_natural_share_reports_recent_frames_before_and_after() -> None:
    s = DaemonStats()
    assert s.report(0)["natural"] is None  # nothing judged yet (or a model without a band)
    for i in range(10):
        s.natural.add(raw=i < 2, corrected=i < 9)
    assert s.report(0)["natural"] == {"frames": 10, "raw": 0.2, "corrected": 0.9}
    s.natural.clear()
    assert s.report(0)["natural"] is None


def test_natural_share_keeps_a_window() -> None:
    share = NaturalShare(size=4)
    for raw in (True, True, False, False, False, False):
        share.add(raw, True)
    assert share.summary() == {"frames": 4, "raw": 0.0, "corrected": 1.0}
