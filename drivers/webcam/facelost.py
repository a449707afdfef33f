"""What the webcam publishes while the face is lost: hold the last weights, then ease them to neutral.

A face turned away or a hand over it for a few frames should not snap the avatar to rest; a face gone for good
should not freeze it mid-expression either. After ``hold_s`` seconds without a face the weights ease to 0 (neutral)
over ``ease_s`` seconds along a smoothstep; once there, nothing more is published until the face comes back.
"""

from __future__ import annotations

import numpy as np

HOLD_S = 0.5
EASE_S = 0.5


def smoothstep(t: float) -> float:
    """0 → 1 on t in [0, 1] with zero slope at both ends; clamped outside."""
    t = min(max(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


class FaceLostHold:
    """Feed it each frame's weights (or None when no face) with the frame time; it says what to publish."""

    def __init__(self, *, hold_s: float = HOLD_S, ease_s: float = EASE_S) -> None:
        if hold_s < 0 or ease_s < 0:
            raise ValueError("hold and ease times must be >= 0")
        self.hold_s, self.ease_s = hold_s, ease_s
        self._last: np.ndarray | None = None
        self._lost_at: float | None = None

    @property
    def lost(self) -> bool:
        """Whether the face is currently missing."""
        return self._lost_at is not None

    def update(self, weights: np.ndarray | None, t: float) -> np.ndarray | None:
        """Weights float32[52] to publish at time ``t`` (seconds), or None when there is nothing new to publish
        (no face seen yet, or the ease to neutral has finished)."""
        if weights is not None:
            self._last, self._lost_at = np.asarray(weights, np.float32), None
            return self._last
        if self._last is None:
            return None
        if self._lost_at is None:
            self._lost_at = t
        elapsed = t - self._lost_at
        if elapsed < self.hold_s:
            return self._last
        if elapsed >= self.hold_s + self.ease_s:
            neutral = np.zeros_like(self._last)
            self._last = None  # neutral is published once; then quiet until the face is back
            return neutral
        fade = smoothstep((elapsed - self.hold_s) / self.ease_s)
        return self._last * np.float32(1.0 - fade)
