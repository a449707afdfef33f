"""One Euro smoothing of poses: jitter at rest shrinks, a turn is followed, q and −q are one rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onmodel.drivers.webcam.pose_filter import PoseFilter, PoseSmoothing
from onmodel.pose import Pose, angle_between

RATE = 30.0


#: Landmark jitter of about a third of a degree and 2 mm, frame to frame.
def _jittery(rng: np.random.Generator, n: int, yaw: float = 0.3) -> list[Pose]:
    return [Pose.from_euler((yaw + rng.normal(0, 0.005), rng.normal(0, 0.005), 0.0),
                            head_position=(rng.normal(0, 0.002), 0.0, -0.5)) for _ in range(n)]


def test_jitter_of_a_still_head_shrinks():
    rng = np.random.default_rng(3)
    poses = _jittery(rng, 120)
    smooth = PoseFilter()
    out = [smooth(p, i / RATE) for i, p in enumerate(poses)]
    still = Pose.from_euler((0.3, 0.0, 0.0), head_position=(0.0, 0.0, -0.5))
    raw_error = np.median([angle_between(p.head_rotation, still.head_rotation) for p in poses[30:]])
    smooth_error = np.median([angle_between(p.head_rotation, still.head_rotation) for p in out[30:]])
    assert smooth_error < raw_error / 2
    raw_x = np.std([p.head_position[0] for p in poses[30:]])
    assert np.std([p.head_position[0] for p in out[30:]]) < raw_x / 2


def test_a_quick_turn_is_followed_with_little_lag():
    smooth = PoseFilter()
    for i in range(10):
        smooth(Pose(), i / RATE)
    turned = Pose.from_euler((math.radians(40), 0.0, 0.0))
    out = [smooth(turned, (10 + i) / RATE) for i in range(10)]
    assert angle_between(out[-1].head_rotation, turned.head_rotation) < math.radians(1)
    assert angle_between(out[2].head_rotation, turned.head_rotation) < math.radians(20)


def test_a_negated_quaternion_is_no_movement():
    smooth = PoseFilter()
    q = Pose.from_euler((0.5, 0.2, 0.0)).head_rotation
    smooth(Pose(q), 0.0)
    out = smooth(Pose((-q[0], -q[1], -q[2], -q[3])), 1 / RATE)
    assert angle_between(out.head_rotation, q) == pytest.approx(0.0, abs=1e-6)


def test_first_pose_and_repeated_times_pass_through():
    smooth = PoseFilter()
    p = Pose.from_euler((0.1, 0.2, 0.3), head_position=(0.0, 0.0, -0.6))
    assert smooth(p, 5.0) == p
    assert smooth(Pose(), 5.0) == p  # same timestamp: nothing new


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="min_cutoff"):
        PoseFilter(PoseSmoothing(min_cutoff=0.0))
