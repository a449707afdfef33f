"""One Euro smoothing of a pose (Casiez, Roussel, Vogel, CHI 2012), on rotations as rotations.

The One Euro filter is a low-pass whose cutoff rises with speed (``cutoff = min_cutoff + beta · speed``, the speed
itself low-passed at ``d_cutoff``): a still head is held steady, a quick turn passes with little lag. Filtering a
quaternion's four numbers one by one would leave the unit sphere and treat q and −q as far apart, so here the speed
of a rotation is its angle turned per second and each step moves the estimate along the shorter arc towards the new
sample (slerp) by the filter's weight; positions move along a straight line, their speed in metres per second.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from onmodel.pose import Pose, Quaternion, Vector3, angle_between, slerp

T = TypeVar("T")


def smoothing_factor(dt: float, cutoff: float) -> float:
    """The exponential smoothing weight of a low-pass at ``cutoff`` Hz for a step of ``dt`` seconds."""
    tau = 1.0 / (2.0 * math.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


class OneEuro(Generic[T]):
    """One Euro on any space with a distance and a way to move part of the way between two points."""

    def __init__(self, distance: Callable[[T, T], float], towards: Callable[[T, T, float], T], *,
                 min_cutoff: float, beta: float, d_cutoff: float) -> None:
        if min_cutoff <= 0 or d_cutoff <= 0 or beta < 0:
            raise ValueError(f"need min_cutoff > 0, d_cutoff > 0, beta >= 0; got {min_cutoff}, {d_cutoff}, {beta}")
        self.distance, self.towards = distance, towards
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff, beta, d_cutoff
        self._x: T | None = None
        self._speed = 0.0
        self._t = 0.0

    def reset(self) -> None:
        self._x, self._speed = None, 0.0

    def __call__(self, x: T, t: float) -> T:
        """The filtered value of ``x`` observed at time ``t`` (seconds)."""
        if self._x is None:
            self._x, self._speed, self._t = x, 0.0, t
            return x
        dt = t - self._t
        if dt <= 0:  # a repeated timestamp: nothing new to filter in
            return self._x
        speed = self.distance(self._x, x) / dt
        self._speed += smoothing_factor(dt, self.d_cutoff) * (speed - self._speed)
        cutoff = self.min_cutoff + self.beta * self._speed
        self._x = self.towards(self._x, x, smoothing_factor(dt, cutoff))
        self._t = t
        return self._x


def _lerp(a: Vector3, b: Vector3, t: float) -> Vector3:
    return (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2]))


def _distance(a: Vector3, b: Vector3) -> float:
    return math.dist(a, b)


@dataclass(frozen=True)
class PoseSmoothing:
    """One Euro settings: cutoffs in Hz; ``beta`` per rad/s for rotations, ``position_beta`` per m/s."""

    min_cutoff: float = 1.0
    beta: float = 2.0
    position_beta: float = 20.0
    d_cutoff: float = 1.0


class PoseFilter:
    """Smooths head rotation, head position and each eye's rotation, each with its own One Euro filter."""

    def __init__(self, settings: PoseSmoothing | None = None) -> None:
        s = settings or PoseSmoothing()

        def rotation() -> OneEuro[Quaternion]:
            return OneEuro(angle_between, slerp, min_cutoff=s.min_cutoff, beta=s.beta, d_cutoff=s.d_cutoff)

        self._head, self._left, self._right = rotation(), rotation(), rotation()
        self._position: OneEuro[Vector3] = OneEuro(_distance, _lerp, min_cutoff=s.min_cutoff,
                                                   beta=s.position_beta, d_cutoff=s.d_cutoff)

    def reset(self) -> None:
        """Start afresh (the face was lost): the next pose passes unfiltered."""
        for f in (self._head, self._left, self._right, self._position):
            f.reset()

    def __call__(self, pose: Pose, t: float) -> Pose:
        """The smoothed pose for ``pose`` observed at time ``t`` (seconds)."""
        return Pose(self._head(pose.head_rotation, t), self._position(pose.head_position, t),
                    self._left(pose.left_eye, t), self._right(pose.right_eye, t))
