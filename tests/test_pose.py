"""The shared pose type: Euler ↔ quaternion round trips and the documented sign conventions."""

import math

import numpy as np
import pytest

from onmodel.pose import (
    IDENTITY,
    Pose,
    angle_between,
    conjugate,
    multiply,
    quaternion_from_euler,
    quaternion_from_matrix,
    rotation_matrix,
    slerp,
)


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


@pytest.mark.parametrize("angles", [(0.3, -0.2, 0.1), (-2.9, 0.4, 3.0), (0.0, 0.0, 0.0), (math.pi, 0.0, 0.0),
                                    (0.0, math.pi / 2 - 1e-3, 0.0), (1.0, 0.0, math.pi)])
def test_matrix_round_trips_to_the_same_rotation(angles: tuple[float, float, float]) -> None:
    q = quaternion_from_euler(*angles)
    back = quaternion_from_matrix(rotation_matrix(q))
    assert back[3] >= 0
    assert np.allclose(rotation_matrix(back), rotation_matrix(q), atol=1e-12)
    assert angle_between(back, q) == pytest.approx(0.0, abs=1e-6)


def test_product_composes_and_conjugate_inverts() -> None:
    a, b = quaternion_from_euler(0.3, -0.2, 0.1), quaternion_from_euler(-0.5, 0.4, 0.2)
    assert np.allclose(rotation_matrix(multiply(a, b)), rotation_matrix(a) @ rotation_matrix(b))
    assert angle_between(multiply(conjugate(a), a), IDENTITY) == pytest.approx(0.0, abs=1e-7)


def test_slerp_follows_the_shorter_arc_at_constant_speed() -> None:
    a, b = IDENTITY, quaternion_from_euler(1.2, 0.0, 0.0)
    negated = (-b[0], -b[1], -b[2], -b[3])
    for t in (0.0, 0.25, 0.5, 1.0):
        assert angle_between(slerp(a, b, t), a) == pytest.approx(1.2 * t)
        assert angle_between(slerp(a, negated, t), a) == pytest.approx(1.2 * t)  # -q is the same rotation
    assert angle_between(slerp(b, b, 0.5), b) == pytest.approx(0.0, abs=1e-7)


def test_a_mirrored_pose_is_the_reflection_of_the_head_and_swaps_the_eyes() -> None:
    pose = Pose.from_euler((0.3, 0.2, -0.1), left_eye=(0.25, 0.1, 0.0), right_eye=(-0.05, 0.15, 0.0),
                           head_position=(0.02, -0.01, 0.4))
    mirrored = pose.mirrored()
    assert mirrored.head_euler() == pytest.approx((-0.3, 0.2, 0.1))  # yaw and roll change sign, pitch stays
    assert mirrored.head_position == pytest.approx((-0.02, -0.01, 0.4))
    left, right = mirrored.eye_euler()
    assert left == pytest.approx((0.05, 0.15, 0.0)) and right == pytest.approx((-0.25, 0.1, 0.0))
    # it is the reflection M R M of the rotation matrix (M = diag(-1, 1, 1)), and twice is the pose itself
    m = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(rotation_matrix(mirrored.head_rotation), m @ rotation_matrix(pose.head_rotation) @ m,
                               atol=1e-12)
    assert mirrored.mirrored() == pose
