"""Per-source clock offsets from arrival times: a clock seconds off is taken out to within the least delay, a clock
in step (or a host on the same machine) is believed as it is, and latency figures stay right across hosts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onmodel.daemon.clock import BEHIND_TRUST_NS, SourceClocks
from onmodel.paths import bundled_takes
from tests.daemon.daemon_helpers import Daemon, wait_for

MS = 1_000_000


def _feed(clocks: SourceClocks, source: str, offset_ns: int, delays_ms: list[float], start_ns: int = 10**18,
          period_ns: int = 16 * MS) -> int:
    """Frames captured every ``period_ns`` on a clock ``offset_ns`` ahead, arriving ``delays_ms`` later."""
    t = start_ns
    for delay in delays_ms:
        clocks.observe(source, t + offset_ns, t + int(delay * MS))
        t += period_ns
    return t


@pytest.mark.parametrize("offset_s", [10.0, -10.0, 0.5, -2.0, 1800.0])
def test_an_offset_clock_is_taken_out_to_within_the_least_delay(offset_s: float) -> None:
    clocks = SourceClocks()
    delays = np.random.default_rng(1).uniform(0.3, 8.0, 120).tolist()
    _feed(clocks, "alice", int(offset_s * 1e9), delays)
    error = int(offset_s * 1e9) - clocks.offset_ns("alice")
    assert 0 <= error <= min(delays) * MS + 1  # the estimate is short by the least delay, never more, never less
    assert clocks.to_local("alice", 5 * 10**18) == 5 * 10**18 - clocks.offset_ns("alice")


def test_a_clock_in_step_or_slightly_behind_is_believed() -> None:
    clocks = SourceClocks()
    _feed(clocks, "local", 0, [0.05] * 50)  # the same machine: a frame arrives after it was captured
    _feed(clocks, "ntp", -3 * MS, [0.4] * 50)  # hosts NTP keeps within milliseconds
    assert clocks.offset_ns("local") == clocks.offset_ns("ntp") == 0
    _feed(clocks, "behind", -BEHIND_TRUST_NS - 10 * MS, [0.4] * 50)
    assert clocks.offset_ns("behind") < -BEHIND_TRUST_NS
    assert clocks.offset_ns("never-heard") == 0


def test_the_estimate_follows_a_clock_that_was_set_and_forgets_old_extremes() -> None:
    clocks = SourceClocks(window_ns=2_000 * MS)
    t = _feed(clocks, "alice", 10_000 * MS, [1.0] * 200)  # 3.2 s of frames, 10 s ahead
    assert abs(clocks.offset_ns("alice") - 9_999 * MS) <= 1
    _feed(clocks, "alice", 0, [1.0] * 200, start_ns=t)  # its host's clock was set right: within two windows
    assert clocks.offset_ns("alice") == 0


def test_garbage_timestamps_teach_nothing_and_sources_are_bounded() -> None:
    clocks = SourceClocks(limit=3)
    _feed(clocks, "a", 0, [1.0] * 10)
    clocks.observe("a", 10**18 + 7200 * 10**9, 10**18)  # two hours ahead of the daemon: no clock, a bad timestamp
    assert clocks.offset_ns("a") == 0
    for i, name in enumerate("bcd"):
        clocks.observe(name, 10**18 + 5 * 10**9, 10**18 + (i + 1) * 10**9)
    report = clocks.report({name: {} for name in "abcd"})
    assert report["a"] == {"clock_offset_ms": 0.0}  # forgotten: the least recently heard, past the limit
    assert report["d"]["clock_offset_ms"] == 2000.0  # captured at +5 s, received at +3 s


def test_a_driver_ten_seconds_ahead_gives_right_figures_and_no_bad_timestamps(bundle: Path) -> None:
    take = str(bundled_takes()[0])
    with Daemon(bundle) as d:
        drivers = [subprocess.Popen([sys.executable, "-m", "onmodel.cli", "drive", "replay", take, "--input", d.input,
                                     "--control", "", "--source-id", name, "--clock-offset", offset],
                                    env=d.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                   for name, offset in (("skewed", "10"), ("true", "0"))]
        try:
            def enough() -> dict | None:
                stats = d.ctl("stats")
                sources = stats["sources"]
                ok = all(sources.get(n, {}).get("frames_in", 0) >= 120 for n in ("skewed", "true"))
                return stats if ok else None

            stats = wait_for(enough, timeout_s=60)
        finally:
            for proc in drivers:
                proc.terminate()
                proc.wait(15)
    assert stats["bad_timestamps"] == 0 and not stats["drops"].get("stale", 0)
    skewed, true = stats["sources"]["skewed"], stats["sources"]["true"]
    assert true["clock_offset_ms"] == 0.0
    assert 9_999.0 <= skewed["clock_offset_ms"] <= 10_000.0  # short by the least ipc delay, well under 1 ms
    latency = stats["latency_end_to_end"]
    assert 0 < latency["p50_us"] and latency["max_us"] < 1_000_000  # not 10 s, nor negative
