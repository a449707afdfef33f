"""The daemon's pose: merged from the winning source that has one, eased with it, smoothed as rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onmodel.daemon.config import MergeConfig, SmoothingConfig
from onmodel.daemon.merge import Merger
from onmodel.daemon.pose_filter import PoseSmoother, SmoothedPose, toward_rest
from onmodel.pose import Pose

W = np.zeros(52, np.float32)
MS = 1_000_000


def _yaw(pose: Pose | None) -> float:
    assert pose is not None
    return pose.head_euler()[0]


def test_the_pose_comes_from_the_highest_priority_live_source_that_has_one() -> None:
    m = Merger(MergeConfig(priorities={"pad": 10, "cam": 1}, stale_timeout_s=0.5, ease_s=0.5))
    assert m.merged_pose(0) is None
    m.update("old", W, 1, 1, 0, pose=Pose.from_euler((0.1, 0, 0)))
    m.update("cam", W, 1, 1, 0, pose=Pose.from_euler((0.3, 0, 0)))
    m.update("pad", W, 2, 1, 0)  # the top priority, but no pose: it wins channels, not the head
    m.merged(0)
    assert _yaw(m.merged_pose(0)) == pytest.approx(0.3)
    # the camera falls silent: the live source with a pose takes over
    m.update("old", W, 1, 2, 600 * MS, pose=Pose.from_euler((0.1, 0, 0)))
    m.update("pad", W, 2, 2, 600 * MS)
    m.merged(600 * MS)
    assert _yaw(m.merged_pose(600 * MS)) == pytest.approx(0.1)


def test_a_stale_pose_eases_to_rest_with_its_channels_then_goes() -> None:
    m = Merger(MergeConfig(stale_timeout_s=0.5, ease_s=0.5))
    m.update("cam", W, 1, 1, 0, pose=Pose.from_euler((0.4, 0.2, 0), head_position=(0.1, 0, 0.5)))
    m.merged(750 * MS)
    half = m.merged_pose(750 * MS)  # half way through the ease
    assert half is not None and 0.15 < _yaw(half) < 0.25 and half.head_position[0] == pytest.approx(0.05)
    m.merged(1100 * MS)  # eased out: the source is forgotten
    assert m.merged_pose(1100 * MS) is None
    assert toward_rest(Pose.from_euler((0.4, 0, 0)), 0.0).head_rotation == pytest.approx((0, 0, 0, 1))


def test_smoothing_keeps_quaternions_unit_and_continuous_across_the_double_cover() -> None:
    rng = np.random.default_rng(0)
    smoother = PoseSmoother(min_cutoff=1.0, beta=0.0)
    truth = Pose.from_euler((0.3, -0.1, 0.05), (0.1, 0.05, 0), (0.1, 0.05, 0))
    out = []
    for i in range(240):
        noisy = Pose.from_euler(tuple(np.array([0.3, -0.1, 0.05]) + rng.normal(0, 0.03, 3)), (0.1, 0.05, 0),
                                (0.1, 0.05, 0))
        q = noisy.head_rotation
        flipped = Pose(tuple(-v for v in q) if i % 2 else q, noisy.head_position, noisy.left_eye, noisy.right_eye)
        out.append(smoother(flipped, i / 60))  # every other input is -q, the same rotation
    for p in out:
        assert math.isclose(float(np.linalg.norm(p.head_rotation)), 1.0, abs_tol=1e-9)
    tail = np.array([p.head_euler() for p in out[60:]])
    noisy_spread = 0.03
    assert tail.std(axis=0).max() < noisy_spread / 2  # jitter removed, no flip between hemispheres
    np.testing.assert_allclose(tail.mean(axis=0), truth.head_euler(), atol=0.01)


def test_the_stream_smooths_the_pose_exactly_when_the_weights_are_smoothed() -> None:
    stage = SmoothedPose()
    a, b = Pose.from_euler((0.0, 0, 0)), Pose.from_euler((0.5, 0, 0))
    off, on = SmoothingConfig(enabled=False), SmoothingConfig(enabled=True, min_cutoff=1.0, beta=0.0)
    assert stage(a, off, 0.0) is a and stage(b, off, 1 / 60) is b and stage(None, on, 0.0) is None
    stage(a, on, 1.0)
    assert 0.0 < _yaw(stage(b, on, 1.0 + 1 / 60)) < 0.25  # a step is low-passed
