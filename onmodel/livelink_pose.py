"""Live Link Face's nine head and eye angles (``HeadYaw, HeadPitch, HeadRoll, LeftEyeYaw, ... RightEyeRoll``) and
:class:`onmodel.pose.Pose`, both ways.

The app writes the same nine numbers into its CSV takes and its UDP packets (the last 9 of its 61 values; Unreal's
CSV writer and its network publisher take them from one blend-shape map). What they mean, and how it was found:

* **Signs, measured** on the bundled takes (real captures): an eye's yaw is positive when it looks to the subject's
  **right** (``eyeLookInLeft`` / ``eyeLookOutRight`` up), its pitch positive when it looks **down**
  (``eyeLookDown*`` up); ``tests/test_livelink_pose.py`` checks it on every frame that looks far one way. So yaw is
  mirrored against :mod:`onmodel.pose` (yaw > 0 there turns to the subject's left) and pitch agrees.
* **Head like eyes, from the source**: Unreal's ARKit face support (``ToBlendShapeMap``) derives the head's three
  values and each eye's the same way, negating yaw and roll of an unmirrored face alike. So the head follows the
  eyes' signs, and roll, which flips with yaw under a left-right mirror, is mirrored too. (The bundled takes hold
  zero head angles, as the app writes with head rotation off, so the head could not be measured here.)
* **Units: radians**. The takes' eye angles follow their ``eyeLook*`` weights linearly, 0.6 per unit of weight, and
  span ±0.6: ±34° in radians, an eye's range. Unreal's in-engine code divides degrees by 180 instead (1 = 180°); on
  that scale these takes' eyes would turn ±108°, which no eye does, so the app's numbers are taken as radians.

::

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
