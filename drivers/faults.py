"""Device-like faults for a replayed take: what a face tracker does wrong besides jitter, so a demo shows a
correction happen.

A clean capture replayed with Gaussian jitter stays inside the manifold's natural band, so nothing visibly changes.
Real trackers also, now and then:

* **conflict**: drive two channels that cannot both be high at once (a blink with wide-open eyes, a smile with a
  frown, an open jaw with closed lips), for a burst of frames;
* **dropout**: lose a region for a burst (its channels read 0 while the rest of the face goes on);
* **spike**: jump a few channels to full for a frame or two.

:class:`DeviceFaults` starts such an episode on a frame with probability ``rate`` when none is running, and applies
it to each frame until it ends. Seeded, so a replay with the same seed has the same faults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onmodel.schema import DEFAULT_REGIONS, INDEX

#: Channel pairs a face cannot hold high together.
CONFLICTS = (("eyeBlinkLeft", "eyeWideLeft"), ("eyeBlinkRight", "eyeWideRight"), ("mouthSmileLeft", "mouthFrownLeft"),
             ("mouthSmileRight", "mouthFrownRight"), ("jawOpen", "mouthClose"), ("browDownLeft", "browInnerUp"),
             ("mouthPucker", "mouthStretchLeft"), ("cheekPuff", "mouthRollLower"))
#: Regions a dropout may lose.
DROPOUT_REGIONS = ("top", "bottom")
#: Channels a spike may hit: the projected ones (gaze is where one looks, and passes through uncorrected).
_PROJECTED = np.array([INDEX[name] for region in ("top", "bottom") for name in DEFAULT_REGIONS[region]])
#: Frames an episode lasts, (fewest, most), by kind.
DURATIONS = {"conflict": (12, 40), "dropout": (10, 30), "spike": (1, 3)}


@dataclass
class _Episode:
    kind: str
    channels: np.ndarray  # indices
    values: np.ndarray  # what those channels read during the episode
    frames_left: int


class DeviceFaults:
    """Episodes of conflicting channels, dropouts and spikes, one at a time, started with probability ``rate`` on
    each frame that has none."""

    def __init__(self, rate: float, rng: np.random.Generator) -> None:
        if not 0 <= rate <= 1:
            raise ValueError(f"fault rate must be a probability in [0, 1], got {rate}")
        self.rate, self._rng = float(rate), rng
        self._episode: _Episode | None = None
        #: Frames a fault was applied to, by kind.
        self.counts = {kind: 0 for kind in DURATIONS}

    def __call__(self, row: np.ndarray) -> np.ndarray:
        """``row`` (52,) with the running episode's fault applied (a copy; ``row`` itself is left alone)."""
        if self._episode is None and self.rate and self._rng.random() < self.rate:
            self._episode = self._start()
        episode = self._episode
        if episode is None:
            return row
        out = np.array(row, np.float32)
        out[episode.channels] = episode.values
        self.counts[episode.kind] += 1
        episode.frames_left -= 1
        if episode.frames_left <= 0:
            self._episode = None
        return out

    def _start(self) -> _Episode:
        rng = self._rng
        kind = str(rng.choice(list(DURATIONS)))
        fewest, most = DURATIONS[kind]
        frames = int(rng.integers(fewest, most + 1))
        if kind == "conflict":
            pair = CONFLICTS[int(rng.integers(len(CONFLICTS)))]
            channels = np.array([INDEX[name] for name in pair])
            values = rng.uniform(0.75, 1.0, len(channels))
        elif kind == "dropout":
            region = DROPOUT_REGIONS[int(rng.integers(len(DROPOUT_REGIONS)))]
            channels = np.array([INDEX[name] for name in DEFAULT_REGIONS[region]])
            values = np.zeros(len(channels))
        else:
            channels = rng.choice(_PROJECTED, size=int(rng.integers(2, 5)), replace=False)
            values = np.ones(len(channels))
        return _Episode(kind, channels, values.astype(np.float32), frames)
