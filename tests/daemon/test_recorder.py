"""Recording: Live Link Face CSV that the take reader reads back, flushed row by row."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from onmodel.daemon.recorder import TakeRecorder, timecode
from onmodel.schema import LIVELINK_HEADER_ORDER
from onmodel.takes import read_take


def test_recording_reads_back_as_a_live_link_take_while_still_open(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    faces = rng.random((150, 52)).astype(np.float32)
    t0 = 1_700_000_000 * 10**9
    rec = TakeRecorder(tmp_path / "r.csv")
    for i, x in enumerate(faces):
        rec.write(x, t0 + i * 10**9 // 60)
    take = read_take(tmp_path / "r.csv")  # before close: every row is already on disk
    rec.close()
    assert take.format == "livelink" and take.n_frames == 150
    np.testing.assert_allclose(take.weights, faces, atol=1e-9)
    assert take.header is not None and take.header[2:54] == LIVELINK_HEADER_ORDER
    assert take.fps == 60.0


def test_timecode_is_time_of_day_frames_and_fraction() -> None:
    t = (13 * 3600 + 13 * 60 + 4) * 10**9 + 10**9 // 2 + 10**9 // 200
    assert timecode(t) == "13:13:04:30.300"


def test_the_pose_is_recorded_in_the_angle_columns_and_reads_back(tmp_path: Path) -> None:
    from onmodel.livelink_pose import livelink_angles
    from onmodel.pose import Pose

    rec = TakeRecorder(tmp_path / "pose.csv")
    poses = [Pose.from_euler((0.1 * i, -0.05 * i, 0.02 * i), (0.2, 0.1, 0.0), (0.15, 0.1, 0.0)) for i in range(5)]
    for i, pose in enumerate(poses):
        rec.write(np.full(52, 0.1, np.float32), 1_700_000_000_000_000_000 + i * 16_666_667, pose)
    rec.write(np.full(52, 0.1, np.float32), 1_700_000_000_100_000_000)  # no pose: zeros, as the app writes
    rec.close()
    take = read_take(tmp_path / "pose.csv")
    assert take.angles is not None
    np.testing.assert_allclose(take.angles[:5], [livelink_angles(p) for p in poses], atol=1e-9)
    assert not take.angles[5].any()
