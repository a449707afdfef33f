"""How far each source's clock is from the daemon's, estimated from when its frames arrive.

A frame carries the capture time of its source's host. Across hosts that clock may be off by seconds, which would
make every latency figure wrong (or every frame a ``bad_timestamp``). The daemon cannot see the capture, but it
sees the arrival: ``t_capture - t_received = offset - delay``, and the delay is never negative, so the largest value
over a recent window is the offset less the smallest delay in it (on a LAN, a fraction of a millisecond). That
estimate is applied when the source's clock is evidently wrong:

* ahead: a frame that seems captured after it arrived cannot be, so the whole offset is taken out;
* behind by more than :data:`BEHIND_TRUST_NS`: no live frame spends that long in transit at best.

A clock within that margin behind is believed as it is (a host on the same machine, or hosts kept in step by NTP,
within a millisecond of each other), so latency on one machine keeps counting the transport delay.
"""

from __future__ import annotations

from dataclasses import dataclass

#: A source that seems behind by less than this is believed: its least delay over a window could be this long.
BEHIND_TRUST_NS = 50_000_000
#: The estimate is the largest ``t_capture - t_received`` over the last one to two of these.
WINDOW_NS = 2_000_000_000


@dataclass
class _Estimate:
    """Largest ``t_capture - t_received`` over the current and the previous half window (a sliding max in O(1))."""

    current: int
    previous: int
    since_ns: int
    last_ns: int

    def best(self) -> int:
        return max(self.current, self.previous)


class SourceClocks:
    """Per-source clock offsets; at most ``limit`` sources (the least recently heard are forgotten first).

    Frames further than ``max_offset_ns`` from the daemon's clock say nothing about it and are not observed.
    """

    def __init__(self, limit: int = 64, window_ns: int = WINDOW_NS, behind_trust_ns: int = BEHIND_TRUST_NS,
                 max_offset_ns: int = 3600 * 10**9) -> None:
        self._limit, self._half, self._trust, self._max = limit, window_ns // 2, behind_trust_ns, max_offset_ns
        self._sources: dict[str, _Estimate] = {}

    def observe(self, source: str, t_capture_ns: int, t_received_ns: int) -> None:
        """Note a frame of ``source`` stamped ``t_capture_ns`` by its host, received by ``t_received_ns`` (a
        time taken after it arrived: a later one only makes the delay look longer, never the clock look ahead)."""
        skew = t_capture_ns - t_received_ns
        if abs(skew) > self._max:
            return  # not a clock that is off but no clock (zero, garbage): such a frame is a bad timestamp
        est = self._sources.get(source)
        if est is None:
            if len(self._sources) >= self._limit:
                del self._sources[min(self._sources, key=lambda s: self._sources[s].last_ns)]
            self._sources[source] = _Estimate(skew, skew, t_received_ns, t_received_ns)
            return
        if t_received_ns - est.since_ns >= self._half:
            est.previous, est.current, est.since_ns = est.current, skew, t_received_ns
        else:
            est.current = max(est.current, skew)
        est.last_ns = t_received_ns

    def offset_ns(self, source: str) -> int:
        """How far ``source``'s clock runs ahead of the daemon's (negative: behind), 0 while it is believed."""
        est = self._sources.get(source)
        if est is None:
            return 0
        best = est.best()
        return best if best > 0 or best < -self._trust else 0

    def to_local(self, source: str, t_capture_ns: int) -> int:
        """``t_capture_ns`` of ``source`` on the daemon's clock."""
        return t_capture_ns - self.offset_ns(source)

    def report(self, sources: dict[str, dict[str, object]]) -> dict[str, dict[str, object]]:
        """The merger's per-source report with each source's applied ``clock_offset_ms`` added."""
        for name, entry in sources.items():
            entry["clock_offset_ms"] = round(self.offset_ns(name) / 1e6, 3)
        return sources
