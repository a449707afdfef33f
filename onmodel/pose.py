"""Head and eye pose: the one type that drivers, the wire protocol, the daemon and the outputs share.

Frame: right-handed, the subject's head frame as ARKit's face anchor defines it: +x towards the subject's left,
+y up, +z forward out of the face (towards a camera that faces the subject). Rotations are unit quaternions
``(x, y, z, w)``; position is metres in the camera's frame. Euler angles, where a protocol wants them (Live Link Face
CSV, VMC's bones), are radians composed as ``R = Ry(yaw) · Rx(pitch) · Rz(roll)``:

* yaw > 0 turns the face to the subject's left,
* pitch > 0 tips the face down (chin towards the chest),
* roll > 0 tilts the head towards the subject's right shoulder.

Eye rotations use the same frame and composition relative to the head (yaw > 0: the eye looks to the subject's left;
pitch > 0: it looks down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Quaternion = tuple[float, float, float, float]
Vector3 = tuple[float, float, float]
IDENTITY: Quaternion = (0.0, 0.0, 0.0, 1.0)


def quaternion_from_euler(yaw: float, pitch: float, roll: float) -> Quaternion:
    """The unit quaternion of ``Ry(yaw) · Rx(pitch) · Rz(roll)`` (radians)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    # q = qy * qx * qz, each q(axis, angle) = (axis * sin, cos)
    return (
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * cp * cr + sy * sp * sr,
    )


def euler_from_quaternion(q: Quaternion) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` in radians of a unit quaternion, inverse of :func:`quaternion_from_euler`."""
    x, y, z, w = q  # the matrix entries it needs, in scalars: a per-frame cost of the outputs, numpy is 5x slower
    pitch = math.asin(max(-1.0, min(1.0, -2 * (y * z - x * w))))
    yaw = math.atan2(2 * (x * z + y * w), 1 - 2 * (x * x + y * y))
    roll = math.atan2(2 * (x * y + z * w), 1 - 2 * (x * x + z * z))
    return yaw, pitch, roll


def rotation_matrix(q: Quaternion) -> np.ndarray:
    """The 3×3 rotation matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_from_matrix(m: np.ndarray) -> Quaternion:
    """The unit quaternion ``(x, y, z, w)`` of a 3×3 rotation matrix, inverse of :func:`rotation_matrix` (w >= 0)."""
    m = np.asarray(m, np.float64)
    # Shepperd's method: divide by the largest of the four candidates, so no branch loses precision.
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    candidates = (trace, m[0, 0], m[1, 1], m[2, 2])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    sign = -1.0 if q[3] < 0 else 1.0
    x, y, z, w = (float(v) * sign for v in q)
    return (x, y, z, w)


def multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The Hamilton product ``a · b``: the rotation ``b`` followed by ``a``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def conjugate(q: Quaternion) -> Quaternion:
    """The inverse rotation of a unit quaternion."""
    return (-q[0], -q[1], -q[2], q[3])


def angle_between(a: Quaternion, b: Quaternion) -> float:
    """The angle in radians (0 to π) of the rotation that takes ``a`` to ``b``."""
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2.0 * math.acos(min(dot, 1.0))


def slerp(a: Quaternion, b: Quaternion, t: float) -> Quaternion:
    """The rotation a fraction ``t`` of the way from ``a`` to ``b`` along the shorter arc (unit quaternions)."""
    dot = sum(x * y for x, y in zip(a, b, strict=True))
    if dot < 0.0:  # q and −q are the same rotation: take the nearer one
        b, dot = (-b[0], -b[1], -b[2], -b[3]), -dot
    if dot > 0.9995:  # nearly equal: normalised lerp is exact enough and avoids dividing by sin(≈0)
        wa, wb = 1.0 - t, t
    else:
        theta = math.acos(dot)
        wa, wb = math.sin((1.0 - t) * theta) / math.sin(theta), math.sin(t * theta) / math.sin(theta)
    q = [wa * x + wb * y for x, y in zip(a, b, strict=True)]
    norm = math.sqrt(sum(v * v for v in q))
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


def _reflected(q: Quaternion) -> Quaternion:
    """The rotation ``M R M`` for the reflection ``M`` = diag(-1, 1, 1): the same turn seen in a mirror."""
    return (q[0], -q[1], -q[2], q[3])


def _unit(q: Quaternion, name: str) -> Quaternion:
    values = [float(v) for v in q]
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be 4 finite numbers (x, y, z, w), got {q!r}")
    norm = math.sqrt(sum(v * v for v in values))
    if norm < 1e-6:
        raise ValueError(f"{name} must be a rotation, got the zero quaternion")
    if abs(norm - 1.0) < 1e-6:  # unit within float32 precision: keep it, so a decoded pose re-encodes to its bytes
        norm = 1.0
    x, y, z, w = (v / norm for v in values)
    return (x, y, z, w)


@dataclass(frozen=True, slots=True)
class Pose:
    """Head rotation and position, and each eye's rotation relative to the head. Quaternions are normalised."""

    head_rotation: Quaternion = IDENTITY
    head_position: Vector3 = (0.0, 0.0, 0.0)
    left_eye: Quaternion = IDENTITY
    right_eye: Quaternion = IDENTITY

    def __post_init__(self) -> None:
        for name in ("head_rotation", "left_eye", "right_eye"):
            object.__setattr__(self, name, _unit(getattr(self, name), name))
        position = tuple(float(v) for v in self.head_position)
        if len(position) != 3 or not all(math.isfinite(v) for v in position):
            raise ValueError(f"head_position must be 3 finite numbers (metres), got {self.head_position!r}")
        object.__setattr__(self, "head_position", position)

    @classmethod
    def from_euler(cls, head: tuple[float, float, float], left_eye: tuple[float, float, float] = (0.0, 0.0, 0.0),
                   right_eye: tuple[float, float, float] = (0.0, 0.0, 0.0),
                   head_position: Vector3 = (0.0, 0.0, 0.0)) -> Pose:
        """A pose from ``(yaw, pitch, roll)`` radians for the head and each eye."""
        return cls(quaternion_from_euler(*head), head_position, quaternion_from_euler(*left_eye),
                   quaternion_from_euler(*right_eye))

    def head_euler(self) -> tuple[float, float, float]:
        return euler_from_quaternion(self.head_rotation)

    def mirrored(self) -> Pose:
        """The pose seen in a mirror (the subject's left and right swapped, reflected through the x = 0 plane):
        yaw and roll change sign, pitch stays, the position's x changes sign, and the eyes trade places."""
        x, y, z = self.head_position
        return Pose(_reflected(self.head_rotation), (-x, y, z), _reflected(self.right_eye), _reflected(self.left_eye))

    def eye_euler(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        return euler_from_quaternion(self.left_eye), euler_from_quaternion(self.right_eye)
