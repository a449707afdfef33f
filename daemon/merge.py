"""Merge the frames of several sources into one face.

Each source drives the channels in its mask. Per channel the winner is, in order: a live source over a stale one,
then the higher priority, then the source heard from most recently (latest wins). A source silent past
``stale_timeout_s`` is stale: its channels ``hold`` their last values, or ``ease`` linearly back to neutral (0) over
``ease_s`` and the source is then forgotten. Channels nobody drives are neutral. With ``ease_in_s``, a forgotten
source that comes back (the last ``max_sources`` forgotten names are remembered) ramps in from neutral over that
long, so an engine sees its face return smoothly rather than jump.

Intent travels with the channels: a channel of the merged face is *set* (a person set it; the manifold holds it) when
the source that wins it says so in its frames' set mask, *estimated* otherwise. A source that never says (an older
driver) counts as estimated beside sources that do; when no winning source says, the merged intent is unknown (None)
and the projection guesses from how sparse the face is.

The pose (head and eyes) is not a channel: it comes whole from the source that would win a channel they all drove
(live over stale, then priority, then the most recent) among those that send one, eased to the rest pose as its
channels ease; None when no source has one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from onmodel.daemon.config import MergeConfig
from onmodel.daemon.pose_filter import toward_rest
from onmodel.daemon.stats import RateMeter
from onmodel.pose import Pose
from onmodel.schema import ALL_CHANNELS_MASK, N_CHANNELS

log = logging.getLogger(__name__)

_BITS = np.uint64(1) << np.arange(N_CHANNELS, dtype=np.uint64)


def mask_to_bool(mask: int) -> np.ndarray:
    """(52,) bool of the channels set in ``mask``."""
    return (np.uint64(mask) & _BITS) != 0


@dataclass
class Source:
    """What the merger knows of one source. ``values`` (52,) float32; only ``mask`` channels count."""

    name: str
    values: np.ndarray
    mask: int
    channels: np.ndarray  # (52,) bool, from mask
    priority: int
    t_last_ns: int
    last_seq: int
    rate: RateMeter = field(default_factory=RateMeter)
    #: Frames missing from the sequence (lost in transport or at a high-water mark).
    lost: int = 0
    #: Frames received but replaced by a newer one from the same source before they were used (latest wins).
    superseded: int = 0
    #: When it came back after being forgotten, while it ramps in (``ease_in_s``); None otherwise.
    returned_ns: int | None = None
    #: The pose of its newest frame (None: the source sends none).
    pose: Pose | None = None
    #: The channels of its newest frame that a person sets (None: the source does not say).
    set_mask: int | None = None

    def report(self, now_ns: int, stale: bool) -> dict[str, object]:
        return {"frames_in": self.rate.total, "rate_hz": round(self.rate.rate(now_ns), 1), "lost": self.lost,
                "superseded": self.superseded, "priority": self.priority, "stale": stale,
                "channels": int(self.channels.sum()), "age_s": round((now_ns - self.t_last_ns) / 1e9, 3)}


class Merger:
    """Per-source latest values and the rule that turns them into one face."""

    def __init__(self, config: MergeConfig) -> None:
        self.config = config
        self._sources: dict[str, Source] = {}
        #: The counts of sources no longer tracked (eased out or evicted), so that per-source figures plus these
        #: add up exactly to the daemon's totals.
        self.forgotten = {"sources": 0, "frames_in": 0, "lost": 0, "superseded": 0}
        self._timeout_ns = int(config.stale_timeout_s * 1e9)
        self._ease_ns = int(config.ease_s * 1e9)
        self._ease_in_ns = int(config.ease_in_s * 1e9)
        self._gone: dict[str, None] = {}  # names recently forgotten, oldest first (ease-in on their return)

    def __len__(self) -> int:
        return len(self._sources)

    def __contains__(self, name: str) -> bool:
        return name in self._sources

    def update(self, name: str, weights: np.ndarray, mask: int, seq: int, now_ns: int, received: int = 1,
               pose: Pose | None = None, set_mask: int | None = None) -> bool:
        """Take the newest frame of ``name``; ``received`` counts it and the frames it superseded this tick.

        False (frame dropped) when the source is new and ``max_sources`` sources are live.
        """
        src = self._sources.get(name)
        if src is None:
            if len(self._sources) >= self.config.max_sources and not self._evict_stale(now_ns):
                return False
            src = Source(name=name, values=weights, mask=mask, channels=mask_to_bool(mask),
                         priority=int(self.config.priorities.get(name, 0)), t_last_ns=now_ns,
                         last_seq=seq - received)
            self._sources[name] = src
            if name in self._gone:
                del self._gone[name]
                src.returned_ns = now_ns
            log.info("source %r appeared, driving %d channels", name, int(src.channels.sum()))
        elif self._is_stale(src, now_ns):
            log.info("source %r is back", name)
        gap = seq - src.last_seq - received
        if gap > 0:
            src.lost += gap
        # seq going backwards is a restarted driver, not an error: it simply continues from there
        if mask != src.mask:
            src.mask, src.channels = mask, mask_to_bool(mask)
        src.values, src.last_seq, src.t_last_ns, src.pose, src.set_mask = weights, seq, now_ns, pose, set_mask
        src.superseded += received - 1
        src.rate.add(received, now_ns)
        return True

    def merged(self, now_ns: int) -> tuple[np.ndarray, int]:
        """The face now: (52,) float32 and the mask of channels some source drives. Forgets eased-out sources."""
        out, mask, _ = self.merged_with_intent(now_ns)
        return out, mask

    def merged_with_intent(self, now_ns: int, keep: bool = True) -> tuple[np.ndarray, int, int | None]:
        """:meth:`merged`, and the mask of its channels a person sets: the union of the set channels of the sources
        that win those channels (None when no winning source says which channels it sets).

        ``keep=False`` computes the same face and leaves every source as it was: none is forgotten, no ramp ends
        (a rehearsal of the frame path)."""
        out = np.zeros(N_CHANNELS, np.float32)
        mask = set_bits = declared = 0
        ranked = tuple(self._sources.values())  # a copy: a source may be forgotten on the way
        if len(ranked) > 1:
            ranked = tuple(sorted(ranked, key=lambda s: (not self._is_stale(s, now_ns), s.priority, s.t_last_ns)))
        for src in ranked:  # lowest precedence first: later sources overwrite
            gain = self._gain(src, now_ns, keep)
            if gain <= 0.0 and self._is_stale(src, now_ns):  # (a returning source starts its ramp at 0)
                if keep:
                    log.info("source %r stale for %.1f s: eased to neutral, forgotten", src.name,
                             (now_ns - src.t_last_ns) / 1e9)
                    self._forget(src)
                continue
            values = src.values if gain == 1.0 else src.values * np.float32(gain)
            if src.mask == ALL_CHANNELS_MASK:
                out[:] = values  # a whole face: a plain copy costs a tenth of a masked one
            else:
                np.copyto(out, values, where=src.channels)
            mask |= src.mask
            # the channels it wins take its intent, overwriting what lower-precedence sources said of them
            set_bits &= ~src.mask
            declared &= ~src.mask
            if src.set_mask is not None:
                set_bits |= src.set_mask & src.mask
                declared |= src.mask
        return out, mask & ALL_CHANNELS_MASK, set_bits if declared else None

    def merged_pose(self, now_ns: int) -> Pose | None:
        """The pose now: the winning source's among those with one (call after :meth:`merged`, which forgets
        eased-out sources)."""
        with_pose = [s for s in self._sources.values() if s.pose is not None]
        if not with_pose:
            return None
        best = max(with_pose, key=lambda s: (not self._is_stale(s, now_ns), s.priority, s.t_last_ns))
        assert best.pose is not None
        gain = self._gain(best, now_ns)
        return best.pose if gain >= 1.0 else toward_rest(best.pose, gain)

    def easing(self, now_ns: int) -> bool:
        """True while some stale source is still easing to neutral (the face changes without input)."""
        return self.config.stale_policy == "ease" and any(self._is_stale(s, now_ns) for s in self._sources.values())

    def next_stale_ns(self) -> int | None:
        """When the next live source turns stale if it stays silent (None without live sources)."""
        if not self._sources:
            return None
        return min(s.t_last_ns for s in self._sources.values()) + self._timeout_ns

    def report(self, now_ns: int) -> dict[str, dict[str, object]]:
        return {name: s.report(now_ns, self._is_stale(s, now_ns)) for name, s in sorted(self._sources.items())}

    def _is_stale(self, src: Source, now_ns: int) -> bool:
        return now_ns - src.t_last_ns > self._timeout_ns

    def _gain(self, src: Source, now_ns: int, keep: bool = True) -> float:
        if src.returned_ns is not None:
            ramp = (now_ns - src.returned_ns) / self._ease_in_ns
            if ramp < 1.0:
                return min(ramp, self._ease_out(src, now_ns))
            if keep:
                src.returned_ns = None
        return self._ease_out(src, now_ns)

    def _ease_out(self, src: Source, now_ns: int) -> float:
        silent = now_ns - src.t_last_ns - self._timeout_ns
        if silent <= 0 or self.config.stale_policy == "hold":
            return 1.0
        if self._ease_ns == 0:
            return 0.0
        return max(0.0, 1.0 - silent / self._ease_ns)

    def _evict_stale(self, now_ns: int) -> bool:
        stale = [s for s in self._sources.values() if self._is_stale(s, now_ns)]
        if not stale:
            return False
        oldest = min(stale, key=lambda s: s.t_last_ns)
        log.info("source %r evicted (stale) to make room for a new source", oldest.name)
        self._forget(oldest)
        return True

    def _forget(self, src: Source) -> None:
        del self._sources[src.name]
        if self._ease_in_ns:
            self._gone[src.name] = None
            if len(self._gone) > self.config.max_sources:
                del self._gone[next(iter(self._gone))]
        f = self.forgotten
        f["sources"] += 1
        f["frames_in"] += src.rate.total
        f["lost"] += src.lost
        f["superseded"] += src.superseded
