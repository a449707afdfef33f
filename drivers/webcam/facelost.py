"""What the webcam publishes while the face is lost: hold the last face, then ease it to rest.

A face turned away or a hand over it for a few frames should not snap the avatar to rest; a face gone for good
should not freeze it mid-expression either. After ``hold_s`` seconds without a face the weights ease to 0 (neutral)
and the head and eyes turn back to the rest pose (the identity; the head stays where it was) over ``ease_s``
seconds along a smoothstep; then neutral weights and the rest pose (``Pose()``, which lets go of the head) are
published once, and nothing more until the face comes back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onmodel.pose import IDENTITY, Pose, slerp
from onmodel.schema import N_CHANNELS

HOLD_S = 0.5
EASE_S = 0.5


def smoothstep(t: float) -> float:
    """0 → 1 on t in [0, 1] with zero slope at both ends; clamped outside."""
    t = min(max(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class FaceState:
    """One frame's face as published: ARKit weights float32[52] and the head and eye pose."""

    weights: np.ndarray
    pose: Pose = Pose()

    def toward_rest(self, fade: float) -> FaceState:
        """This face a fraction ``fade`` of the way to rest: weights scaled down, rotations turned towards the
        identity along the shorter arc."""
        p = self.pose
        return FaceState(self.weights * np.float32(1.0 - fade),
                         Pose(slerp(p.head_rotation, IDENTITY, fade), p.head_position,
                              slerp(p.left_eye, IDENTITY, fade), slerp(p.right_eye, IDENTITY, fade)))


class FaceLostHold:
    """Feed it each frame's face (or None when there is none) with the frame time; it says what to publish."""

    def __init__(self, *, hold_s: float = HOLD_S, ease_s: float = EASE_S) -> None:
        if hold_s < 0 or ease_s < 0:
            raise ValueError("hold and ease times must be >= 0")
        self.hold_s, self.ease_s = hold_s, ease_s
        self._last: FaceState | None = None
        self._lost_at: float | None = None

    @property
    def lost(self) -> bool:
        """Whether the face is currently missing."""
        return self._lost_at is not None

    def update(self, face: FaceState | None, t: float) -> FaceState | None:
        """The face to publish at time ``t`` (seconds), or None when there is nothing new to publish (no face seen
        yet, or the ease to rest has finished)."""
        if face is not None:
            self._last, self._lost_at = face, None
            return face
        if self._last is None:
            return None
        if self._lost_at is None:
            self._lost_at = t
        elapsed = t - self._lost_at
        if elapsed < self.hold_s:
            return self._last
        if elapsed >= self.hold_s + self.ease_s:
            self._last = None  # rest is published once; then quiet until the face is back
            return FaceState(np.zeros(N_CHANNELS, np.float32), Pose())  # the rest pose: the head let go
        return self._last.toward_rest(smoothstep((elapsed - self.hold_s) / self.ease_s))
