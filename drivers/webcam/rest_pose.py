"""The user's rest pose: how the head and eyes sit, seen from this camera, when the user faces the screen at rest.

A camera above or beside the screen sees a user who faces the screen as turned; so does a user who sits askew. The
rest pose, captured with the neutral face, is taken out of every later pose: the head's rotation becomes
``rest⁻¹ · rotation`` and its position ``rest⁻¹ · (position − rest position)`` (the offset from where the head
rested, along the rested head's own axes: +z towards the camera, +y up); each eye's rotation likewise loses the
eye's rest rotation. At rest the pose is then the identity at the origin, which is what an avatar's head bone wants.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.errors import InputFormatError
from onmodel.pose import Pose, Quaternion, conjugate, multiply, rotation_matrix

#: The fields of a pose in a calibration file, with how many numbers each holds.
FIELDS = {"head_rotation": 4, "head_position": 3, "left_eye": 4, "right_eye": 4}


def mean_rotation(rotations: Sequence[Quaternion]) -> Quaternion:
    """The mean of rotations that lie close together (a rest pose's frames): the normalised sum after turning each
    onto the first one's hemisphere, since q and −q are the same rotation."""
    q = np.array(rotations, np.float64)
    q[q @ q[0] < 0] *= -1
    x, y, z, w = q.sum(axis=0) / np.linalg.norm(q.sum(axis=0))
    return (float(x), float(y), float(z), float(w))


@dataclass(frozen=True)
class RestPose:
    """The rest pose as the camera saw it; the identity pose (the default) changes nothing."""

    pose: Pose = Pose()

    @classmethod
    def from_poses(cls, poses: Sequence[Pose]) -> RestPose:
        """The rest pose of some frames of a user at rest: their mean rotations and position."""
        if not poses:
            raise ValueError("need at least one pose")
        position = np.mean([p.head_position for p in poses], axis=0)
        return cls(Pose(mean_rotation([p.head_rotation for p in poses]), (position[0], position[1], position[2]),
                        mean_rotation([p.left_eye for p in poses]), mean_rotation([p.right_eye for p in poses])))

    def apply(self, pose: Pose) -> Pose:
        """``pose`` relative to the rest pose."""
        rest = self.pose
        offset = rotation_matrix(rest.head_rotation).T @ np.subtract(pose.head_position, rest.head_position)
        return Pose(multiply(conjugate(rest.head_rotation), pose.head_rotation), (offset[0], offset[1], offset[2]),
                    multiply(conjugate(rest.left_eye), pose.left_eye),
                    multiply(conjugate(rest.right_eye), pose.right_eye))

    def to_json(self) -> dict[str, list[float]]:
        return {name: [round(float(v), 7) for v in getattr(self.pose, name)] for name in FIELDS}

    @classmethod
    def from_json(cls, table: object, path: str | Path | None = None) -> RestPose:
        """The rest pose of a :meth:`to_json` table; InputFormatError naming ``path`` and the field that is wrong."""
        if not isinstance(table, dict):
            raise InputFormatError("expected an object", path=path, field="pose")
        for name in table:
            if name not in FIELDS:
                raise InputFormatError("unknown field", path=path, field=f"pose.{name}")
        values: dict[str, Any] = {}
        for name, size in FIELDS.items():
            value = table.get(name)
            if (not isinstance(value, list) or len(value) != size
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                raise InputFormatError(f"expected {size} numbers, got {value!r}", path=path, field=f"pose.{name}")
            values[name] = tuple(float(v) for v in value)
        try:
            return cls(Pose(**values))
        except ValueError as err:  # a zero quaternion, a non-finite number: Pose names the field
            raise InputFormatError(str(err), path=path, field="pose") from err
