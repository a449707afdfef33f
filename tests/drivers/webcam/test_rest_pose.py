"""The rest pose: taken out of later poses, averaged from frames, saved with the neutral calibration."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from onmodel.drivers.webcam.calibration import NeutralCalibration
from onmodel.drivers.webcam.rest_pose import RestPose, mean_rotation
from onmodel.errors import InputFormatError
from onmodel.pose import IDENTITY, Pose, angle_between, multiply, quaternion_from_euler
from onmodel.schema import N_CHANNELS

#: A camera above the screen sees the user who faces the screen pitched down and a little turned.
REST = Pose.from_euler((0.1, 0.25, 0.0), left_eye=(0.05, -0.1, 0.0), right_eye=(-0.05, -0.1, 0.0),
                       head_position=(0.03, -0.12, -0.55))


def test_the_rest_pose_reads_as_identity_at_the_origin():
    out = RestPose(REST).apply(REST)
    for q in (out.head_rotation, out.left_eye, out.right_eye):
        assert angle_between(q, IDENTITY) == pytest.approx(0.0, abs=1e-7)
    np.testing.assert_allclose(out.head_position, 0.0, atol=1e-12)


def test_a_turn_from_rest_reads_as_that_turn():
    turn = quaternion_from_euler(0.4, 0.0, 0.0)
    turned = Pose(multiply(REST.head_rotation, turn), REST.head_position, REST.left_eye, REST.right_eye)
    out = RestPose(REST).apply(turned)
    assert angle_between(out.head_rotation, turn) == pytest.approx(0.0, abs=1e-7)
    assert out.head_euler()[0] == pytest.approx(0.4)


def test_leaning_towards_the_camera_is_forward_along_the_rested_head():
    closer = Pose(REST.head_rotation, (0.03, -0.12, -0.45), REST.left_eye, REST.right_eye)
    x, y, z = RestPose(REST).apply(closer).head_position
    assert z > 0.08 and abs(x) < 0.03  # +z is out of the (rested) face, towards the camera


def test_mean_rotation_is_robust_to_the_sign_of_each_quaternion():
    qs = [quaternion_from_euler(0.3 + d, 0.0, 0.0) for d in (-0.02, 0.0, 0.02)]
    qs[1] = (-qs[1][0], -qs[1][1], -qs[1][2], -qs[1][3])
    assert angle_between(mean_rotation(qs), quaternion_from_euler(0.3, 0.0, 0.0)) < 1e-6


def test_calibration_file_keeps_the_rest_pose(tmp_path):
    frames = np.zeros((3, N_CHANNELS), np.float32)
    cal = NeutralCalibration.from_frames(frames, [REST, REST, REST])
    path = tmp_path / "cal.json"
    cal.save(path)
    back = NeutralCalibration.load(path)
    assert angle_between(back.pose.pose.head_rotation, REST.head_rotation) < 1e-6
    np.testing.assert_allclose(back.pose.pose.head_position, REST.head_position, atol=1e-6)


def test_a_file_without_a_pose_rests_at_the_identity(tmp_path):
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"rest": {"jawOpen": 0.1}}))
    assert NeutralCalibration.load(path).pose.pose == Pose()


@pytest.mark.parametrize("pose, field", [
    ({"head_rotation": [0, 0, 0]}, "pose.head_rotation"),
    ({**RestPose(REST).to_json(), "left_eye": [0, 0, 0, 0]}, "pose"),
    ({**RestPose(REST).to_json(), "tilt": [1]}, "pose.tilt"),
    ({**RestPose(REST).to_json(), "head_position": [0, math.inf, 0]}, "pose"),
    ([1, 2], "pose"),
])
def test_a_bad_pose_in_the_file_names_the_field(tmp_path, pose, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"rest": {}, "pose": pose}).replace("Infinity", "1e999"))
    with pytest.raises(InputFormatError, match=rf"bad.json \[{field}\]"):
        NeutralCalibration.load(path)
