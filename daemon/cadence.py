"""When the next frame of a steady input is due, so the daemon can rehearse its frame path just before it.

Between frames at device rates (60 Hz: 16 ms apart) the caches, branch predictors and page tables the frame path
uses go cold, and the next frame then costs several times its warm work. Running the same path on the last frame a
moment before the next one arrives (:meth:`onmodel.daemon.service.DaemonService._rehearse`) leaves it warm. That is
only worth its CPU while arrivals are steady enough to predict: several sources at different rates, a stalled driver
or an idle input get no rehearsal.
"""

from __future__ import annotations

from collections import deque
from itertools import islice

#: How long before the predicted arrival the rehearsal is due. The poll that waits for it counts whole milliseconds
#: (rounded up), so it runs 2-3 ms early: past the arrival jitter of a device stream, close enough to stay warm.
LEAD_NS = 3_000_000
#: Intervals the prediction is judged on.
INTERVALS = 8
#: Arrivals are steady when every one of those intervals is within this share of their median, but for the longest
#: and the shortest: one frame late (a long interval, then a short one as the source keeps its clock) or one wake-up
#: of the daemon delayed by a loaded machine would otherwise leave the next eight frames unrehearsed (17 such
#: intervals in 600 frames on the loaded 2-core benchmark machine cost a quarter of the rehearsals).
JITTER = 0.25
#: Periods the rehearsal serves: above 250 Hz the frames come too close together to go cold (and a rehearsal
#: 2 ms early would fall on the previous frame); below 4 Hz a second of frame work per frame buys nothing visible.
MIN_PERIOD_NS = 4_000_000
MAX_PERIOD_NS = 250_000_000


class Cadence:
    """The arrival times of recent frames, and when the next rehearsal is due (once per expected frame)."""

    def __init__(self, lead_ns: int = LEAD_NS) -> None:
        self.lead_ns = lead_ns
        self._arrivals: deque[int] = deque(maxlen=INTERVALS + 1)
        self._due_ns: int | None = None

    def arrived(self, t_ns: int) -> None:
        """A frame arrived at ``t_ns``: the rehearsal for the next one is due one period later, less the lead."""
        self._arrivals.append(t_ns)
        period = self.period_ns()
        self._due_ns = None if period is None else t_ns + period - self.lead_ns

    def period_ns(self) -> int | None:
        """The median interval of the last :data:`INTERVALS`, when all but the longest and the shortest are within
        :data:`JITTER` of it and it lies in the served range; None otherwise (too few arrivals, irregular, too fast or
        too slow)."""
        t = self._arrivals
        if len(t) <= INTERVALS:
            return None
        gaps = sorted(b - a for a, b in zip(t, islice(t, 1, None), strict=False))
        period = gaps[len(gaps) // 2]
        if not MIN_PERIOD_NS <= period <= MAX_PERIOD_NS:
            return None
        if gaps[1] < period * (1.0 - JITTER) or gaps[-2] > period * (1.0 + JITTER):
            return None
        return period

    def due_ns(self) -> int | None:
        """When to rehearse (None: no rehearsal pending until the next arrival)."""
        return self._due_ns

    def rehearsed(self) -> None:
        """The rehearsal for the expected frame ran: none again before the next arrival."""
        self._due_ns = None
