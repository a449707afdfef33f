"""The shared pose type: Euler ↔ quaternion round trips and the documented sign conventions."""

import math

import numpy as np
import pytest

from onmodel.pose import Pose, quaternion_from_euler, rotation_matrix


@pytest.mark.parametrize("angles", [(0.3, -0.2, 0.1), (-1.0, 0.5, -0.4), (0.0, 0.0, 0.0), (2.5, 1.2, -2.0)])
def test_euler_round_trips(angles: tuple[float, float, float]) -> None:
    pose = Pose.from_euler(angles, left_eye=angles, right_eye=(0.1, 0.0, 0.0))
    assert np.allclose(pose.head_euler(), angles, atol=1e-9)
    assert np.allclose(pose.eye_euler()[0], angles, atol=1e-9)


def test_signs_follow_the_documented_frame() -> None:
    forward = np.array([0.0, 0.0, 1.0])
    # yaw > 0 turns the face's forward axis towards the subject's left (+x)
    assert (rotation_matrix(quaternion_from_euler(0.3, 0, 0)) @ forward)[0] > 0
    # pitch > 0 tips the face down (-y)
    assert (rotation_matrix(quaternion_from_euler(0, 0.3, 0)) @ forward)[1] < 0
    # roll > 0 lifts the subject's left side (+x axis rotates towards +y): a tilt towards the right shoulder
    assert (rotation_matrix(quaternion_from_euler(0, 0, 0.3)) @ np.array([1.0, 0, 0]))[1] > 0


def test_composition_order_is_yaw_pitch_roll() -> None:
    def axis(a: str, t: float) -> np.ndarray:
        c, s = math.cos(t), math.sin(t)
        return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[a]
    expected = axis("y", 0.4) @ axis("x", -0.3) @ axis("z", 0.2)
    assert np.allclose(rotation_matrix(quaternion_from_euler(0.4, -0.3, 0.2)), expected)


def test_bad_values_are_refused_with_the_field_named() -> None:
    with pytest.raises(ValueError, match="head_rotation"):
        Pose(head_rotation=(0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="head_position"):
        Pose(head_position=(0.0, math.nan, 0.0))
    assert Pose(head_rotation=(0.0, 0.0, 0.0, 2.0)).head_rotation == (0.0, 0.0, 0.0, 1.0)
