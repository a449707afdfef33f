"""Live Link Face's nine angles and onmodel's pose: the documented signs hold on real takes, and both ways agree."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.livelink_pose import livelink_angles, pose_from_livelink, poses_from_take
from onmodel.paths import bundled_takes
from onmodel.pose import Pose
from onmodel.schema import INDEX
from onmodel.takes import read_take


@pytest.mark.parametrize("path", bundled_takes())
def test_the_eye_signs_follow_the_takes_own_eye_look_weights(path):
    """Where a take's eyes look far one way by its blendshapes, onmodel's eye pose must point the same way."""
    take = read_take(path)
    assert take.angles is not None
    poses = poses_from_take(take.angles)
    assert poses is not None
    w = take.weights
    for eye, side in ((0, "Left"), (1, "Right")):
        euler = np.array([p.eye_euler()[eye] for p in poses])
        # the subject's left: the left eye looks out, the right eye looks in; yaw > 0 in onmodel
        to_left = w[:, INDEX[f"eyeLookOut{side}" if side == "Left" else f"eyeLookIn{side}"]] > 0.4
        to_right = w[:, INDEX[f"eyeLookIn{side}" if side == "Left" else f"eyeLookOut{side}"]] > 0.4
        down, up = w[:, INDEX[f"eyeLookDown{side}"]] > 0.4, w[:, INDEX[f"eyeLookUp{side}"]] > 0.4
        for chosen, axis, sign in ((to_left, 0, 1), (to_right, 0, -1), (down, 1, 1), (up, 1, -1)):
            if chosen.any():
                assert np.all(np.sign(euler[chosen, axis]) == sign), (path.name, side, axis)
        assert to_left.any() and to_right.any() and down.any()  # the takes sweep the eyes every way


def test_angles_and_pose_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        angles = rng.uniform(-0.6, 0.6, 9)
        np.testing.assert_allclose(livelink_angles(pose_from_livelink(angles)), angles, atol=1e-9)
    assert livelink_angles(None) == [0.0] * 9


def test_zero_head_is_no_head_turn_and_all_zero_takes_carry_no_pose():
    pose = pose_from_livelink([0, 0, 0, 0.3, 0.1, 0, -0.2, 0.1, 0])
    assert pose.head_rotation == pytest.approx((0, 0, 0, 1)) and pose.left_eye != Pose().left_eye
    assert poses_from_take(np.zeros((10, 9))) is None and poses_from_take(None) is None
