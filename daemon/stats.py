"""Counters the daemon reports over its control channel: rates, drops by reason, latency percentiles."""

from __future__ import annotations

from collections import Counter, deque

import numpy as np


class RateMeter:
    """Events per second over roughly the last ``window_s`` seconds (cheap: one sample kept per ``step``)."""

    def __init__(self, window_s: float = 2.0, steps: int = 8) -> None:
        self.total = 0
        self._step_ns = int(window_s * 1e9 / steps)
        self._samples: deque[tuple[int, int]] = deque(maxlen=steps + 1)

    def add(self, n: int, now_ns: int) -> None:
        self.total += n
        if not self._samples or now_ns - self._samples[-1][0] >= self._step_ns:
            self._samples.append((now_ns, self.total))

    def rate(self, now_ns: int) -> float:
        """Events per second since the oldest kept sample (0 when silent for a whole window)."""
        if not self._samples:
            return 0.0
        t0, n0 = self._samples[0]
        if now_ns - self._samples[-1][0] > self._step_ns * (self._samples.maxlen or 1):
            return 0.0
        span = (now_ns - t0) / 1e9
        return (self.total - n0) / span if span > 0 else 0.0


class LatencyWindow:
    """The last ``size`` latencies in nanoseconds, summarised as percentiles in microseconds."""

    def __init__(self, size: int = 4096) -> None:
        self._buf = np.zeros(size, np.int64)
        self._n = 0

    def add(self, ns: int) -> None:
        self._buf[self._n % self._buf.size] = ns
        self._n += 1

    def summary(self) -> dict[str, float]:
        data = self._buf[: min(self._n, self._buf.size)]
        if data.size == 0:
            return {"n": 0}
        p50, p90, p99 = np.percentile(data, [50, 90, 99]) / 1e3
        return {"n": int(data.size), "p50_us": round(float(p50), 1), "p90_us": round(float(p90), 1),
                "p99_us": round(float(p99), 1), "max_us": round(float(data.max()) / 1e3, 1)}


class NaturalShare:
    """The share of the last ``size`` output frames that were natural (within the model's band in every region),
    before and after correction: the one threshold the model's manifest calibrates."""

    def __init__(self, size: int = 1024) -> None:
        self._raw: deque[bool] = deque(maxlen=size)
        self._corrected: deque[bool] = deque(maxlen=size)

    def add(self, raw: bool, corrected: bool) -> None:
        self._raw.append(raw)
        self._corrected.append(corrected)

    def clear(self) -> None:
        """Forget what an earlier model judged (its band does not apply to the next one)."""
        self._raw.clear()
        self._corrected.clear()

    def summary(self) -> dict[str, float | int] | None:
        if not self._raw:
            return None
        n = len(self._raw)
        return {"frames": n, "raw": round(sum(self._raw) / n, 3), "corrected": round(sum(self._corrected) / n, 3)}


class DaemonStats:
    """Everything the ``stats`` control command reports, apart from the per-source table (the merger's)."""

    def __init__(self) -> None:
        self.frames_out = RateMeter()
        self.drops: Counter[str] = Counter()
        self.clamped_frames = 0
        #: Frames whose capture time was too far from the daemon's clock to use (the receive time stood in).
        self.bad_timestamps = 0
        #: Daemon's own time per frame: receipt to send (t_out - t_in).
        self.processing = LatencyWindow()
        #: Capture (at the driver) to send.
        self.end_to_end = LatencyWindow()
        #: Messages waiting in the input socket at the last drain, and the most seen.
        self.queue_depth = 0
        self.queue_depth_max = 0
        #: Times every socket was closed and bound again because peers' unfinished messages held too much memory.
        self.socket_resets = 0
        #: Connections dropped because that one peer's unfinished message held too much memory (the others kept theirs).
        self.peers_dropped = 0
        #: Natural share of recent frames; stays empty for a model without a natural band.
        self.natural = NaturalShare()
        #: Rehearsals of the frame path before a steady input's next frame (``prewarm``).
        self.prewarmed = 0

    def drained(self, n: int) -> None:
        self.queue_depth = n
        self.queue_depth_max = max(self.queue_depth_max, n)

    def report(self, now_ns: int) -> dict[str, object]:
        return {
            "frames_out": self.frames_out.total,
            "rate_out_hz": round(self.frames_out.rate(now_ns), 1),
            "drops": dict(self.drops),
            "clamped_frames": self.clamped_frames,
            "bad_timestamps": self.bad_timestamps,
            "latency_processing": self.processing.summary(),
            "latency_end_to_end": self.end_to_end.summary(),
            "queue_depth": self.queue_depth,
            "queue_depth_max": self.queue_depth_max,
            "socket_resets": self.socket_resets,
            "peers_dropped": self.peers_dropped,
            "natural": self.natural.summary(),
            "prewarmed": self.prewarmed,
        }
