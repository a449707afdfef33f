"""What the daemon does to a pose: smooth it like the weights (One Euro), and ease it to the rest pose.

Quaternions are smoothed component-wise with two guards that make that sound for rotations: sign continuity (q and
-q are the same rotation; each new quaternion is flipped into the hemisphere of the last output, so the filter never
averages across the double cover) and renormalisation of the result. For the small steps between two frames this is
the normalised linear interpolation of slerp's neighbourhood, at a fraction of its cost.
"""

from __future__ import annotations

import numpy as np

from onmodel.daemon.config import SmoothingConfig
from onmodel.daemon.smoothing import OneEuroFilter
from onmodel.pose import IDENTITY, Pose

#: Slices of the quaternions in a pose's 15-vector (head rotation, head position, left eye, right eye).
_QUATERNIONS = (slice(0, 4), slice(7, 11), slice(11, 15))
_REST = np.array([*IDENTITY, 0.0, 0.0, 0.0, *IDENTITY, *IDENTITY])


def pose_vector(pose: Pose) -> np.ndarray:
    """(15,) float64: head quaternion, head position, left eye quaternion, right eye quaternion."""
    return np.array([*pose.head_rotation, *pose.head_position, *pose.left_eye, *pose.right_eye])


def vector_pose(v: np.ndarray) -> Pose:
    """The pose of a 15-vector (quaternions renormalised by Pose)."""
    values = v.tolist()
    x, y, z, w = values[0:4]
    px, py, pz = values[4:7]
    lx, ly, lz, lw = values[7:11]
    rx, ry, rz, rw = values[11:15]
    return Pose((x, y, z, w), (px, py, pz), (lx, ly, lz, lw), (rx, ry, rz, rw))


def _same_hemisphere(v: np.ndarray, reference: np.ndarray) -> np.ndarray:
    for q in _QUATERNIONS:
        if float(np.dot(v[q], reference[q])) < 0.0:
            v[q] = -v[q]
    return v


def toward_rest(pose: Pose, gain: float) -> Pose:
    """``pose`` eased towards the rest pose (identity rotations, zero position): gain 1 is ``pose``, 0 the rest."""
    v = _same_hemisphere(pose_vector(pose), _REST)
    return vector_pose(_REST + gain * (v - _REST))


class PoseSmoother:
    """One Euro smoothing of a pose stream (parameters as :class:`OneEuroFilter`'s)."""

    def __init__(self, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0) -> None:
        self._euro = OneEuroFilter(min_cutoff, beta, d_cutoff)
        self._last: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the stream (its source went away): the next pose passes unfiltered."""
        self._euro.reset()
        self._last = None

    def __call__(self, pose: Pose, t_s: float) -> Pose:
        v = pose_vector(pose)
        if self._last is not None:
            _same_hemisphere(v, self._last)
        self._last = self._euro(v, t_s)
        return vector_pose(self._last)


class SmoothedPose:
    """The output stream's pose smoothing: on exactly when the weights' smoothing is, with its parameters (the
    control channel changes them at run time; a change restarts the filter, as it does the weights')."""

    def __init__(self) -> None:
        self._settings: tuple[float, float, float] | None = None
        self._smoother: PoseSmoother | None = None

    def __call__(self, pose: Pose | None, smoothing: SmoothingConfig, t_s: float) -> Pose | None:
        if pose is None or not smoothing.enabled:
            if self._smoother is not None:
                self._smoother.reset()
            return pose
        settings = (smoothing.min_cutoff, smoothing.beta, smoothing.d_cutoff)
        if self._smoother is None or settings != self._settings:
            self._smoother, self._settings = PoseSmoother(*settings), settings
        return self._smoother(pose, t_s)
