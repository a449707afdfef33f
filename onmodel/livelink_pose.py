"""Live Link Face's nine head and eye angles (``HeadYaw, HeadPitch, HeadRoll, LeftEyeYaw, ... RightEyeRoll``) and
:class:`onmodel.pose.Pose`, both ways.

The app writes the same nine numbers into its CSV takes and its UDP packets (the last 9 of its 61 values). They are
radians: the bundled takes' eye angles span about ±0.6 (±35°, an eye's range) and follow their ``eyeLook*`` weights
one for one. Their signs, measured on those takes: an eye's yaw is positive when it looks to the subject's **right**
(``eyeLookInLeft`` / ``eyeLookOutRight`` up), its pitch positive when it looks **down** (``eyeLookDown*`` up). So
yaw is mirrored against :mod:`onmodel.pose` (yaw > 0 there turns to the subject's left) and pitch agrees. A
left-right mirror flips roll with yaw, so roll is mirrored too, and the head columns are taken to follow the eyes'
convention (the app derives both from ARKit transforms; the bundled takes hold zeros there, as the app writes with
head rotation off, so the head's signs could not be measured here)::

    onmodel yaw   = -HeadYaw      onmodel pitch = HeadPitch      onmodel roll = -HeadRoll   (eyes likewise)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from onmodel.pose import Pose, euler_from_quaternion

#: The Euler sign of each Live Link Face angle against onmodel.pose's (yaw, pitch, roll).
_SIGNS = np.array([-1.0, 1.0, -1.0])


def pose_from_livelink(angles: Sequence[float] | np.ndarray) -> Pose:
    """The pose of nine Live Link Face angles (radians): head yaw/pitch/roll, left eye's, right eye's.

    All-zero head angles are the head looking straight ahead (the app writes zeros with head rotation off); the
    eyes still pass.
    """
    a = (np.asarray(angles, np.float64).reshape(3, 3) * _SIGNS).tolist()
    (hy, hp, hr), (ly, lp, lr), (ry, rp, rr) = a
    return Pose.from_euler((hy, hp, hr), (ly, lp, lr), (ry, rp, rr))


def livelink_angles(pose: Pose | None) -> list[float]:
    """The nine Live Link Face angles (radians) of ``pose``; zeros for None (what the app writes with head and eye
    tracking off). Plain floats: every output calls this every frame."""
    if pose is None:
        return [0.0] * 9
    out: list[float] = []
    for q in (pose.head_rotation, pose.left_eye, pose.right_eye):
        yaw, pitch, roll = euler_from_quaternion(q)
        out += (-yaw, pitch, -roll)  # _SIGNS
    return out


def poses_from_take(angles: np.ndarray | None) -> list[Pose] | None:
    """Per-frame poses of a take's (n_frames, 9) angle columns; None when it has none or they are all zero (the
    app recorded no head or eye rotation at all, so the take says nothing about pose)."""
    if angles is None or not np.any(angles):
        return None
    return [pose_from_livelink(row) for row in angles]
