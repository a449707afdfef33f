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

    def eye_euler(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        return euler_from_quaternion(self.left_eye), euler_from_quaternion(self.right_eye)
