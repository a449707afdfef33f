"""The webcam driver end to end: a video file stands in for the camera (the hardware boundary)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from onmodel.drivers.base import DeviceError
from onmodel.drivers.host import Host, HostConfig
from onmodel.drivers.webcam.blendshapes import to_arkit
from onmodel.drivers.webcam.calibration import NeutralCalibration
from onmodel.drivers.webcam.driver import (
    CALIBRATION_FRAMES,
    WEBCAM_CHANNELS,
    Source,
    WebcamDriver,
    parse_size,
    parse_source,
)
from onmodel.errors import ConfigError
from onmodel.pose import IDENTITY, angle_between
from onmodel.schema import ARKIT_NAMES, INDEX, MEDIAPIPE_NAMES, mask_of
from onmodel.wire import RawFrame
from tests.drivers.webcam.helpers import astronaut_video

#: The installed console script, run as its own process the way a user runs it.
ONMODEL = str(Path(sys.executable).with_name("onmodel"))


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return astronaut_video(tmp_path_factory.mktemp("webcam") / "astronaut.avi", n=8)


def test_sources_are_told_apart(tmp_path):
    assert parse_source("0") == Source("device", 0)
    assert parse_source("/dev/video2") == Source("device", "/dev/video2")
    assert parse_source("rtsp://cam.local/stream").kind == "stream"
    clip = tmp_path / "clip.avi"
    clip.write_bytes(b"")
    assert parse_source(str(clip)) == Source("file", str(clip))
    with pytest.raises(ConfigError, match="no such video file"):
        parse_source(str(tmp_path / "absent.avi"))


def test_sizes_parse_or_say_what_is_expected():
    assert parse_size("640x480") == (640, 480)
    for bad in ("640", "axb", "8x8"):
        with pytest.raises(ConfigError, match="WIDTHxHEIGHT"):
            parse_size(bad)


def test_missing_camera_is_a_device_error():
    driver = WebcamDriver(Source("device", "/dev/video63"))
    with pytest.raises(DeviceError, match="cannot open"):
        driver.open()
    assert driver.closed


def test_the_driver_claims_exactly_the_channels_the_network_scores():
    # A channel claimed but never estimated would hold every other source's value of it at 0 in the daemon's merge;
    # one estimated but not claimed would be lost. The mask must be what the blendshape head fills.
    filled = to_arkit(np.linspace(0.01, 1.0, len(MEDIAPIPE_NAMES), dtype=np.float32))
    assert {name for name in ARKIT_NAMES if filled[INDEX[name]] != 0} == set(WebcamDriver.channels)
    assert mask_of(WebcamDriver.channels) == mask_of([n for n in MEDIAPIPE_NAMES if n in INDEX])


def test_video_file_plays_at_its_own_rate_and_reads_the_smile(video):
    driver = WebcamDriver(str(video))
    t0 = time.monotonic()
    with driver:
        frames = list(driver)
    elapsed = time.monotonic() - t0
    assert driver.rate_hz == pytest.approx(30)
    assert len(frames) == 8
    assert elapsed >= 0.8 * 7 / 30  # paced like a camera, not read as fast as it decodes
    for frame in frames:
        assert set(frame.values) == set(WEBCAM_CHANNELS)
        assert frame.values["mouthSmileLeft"] > 0.6 and frame.values["mouthSmileRight"] > 0.6
        assert frame.values["mouthSmileLeft"] > frame.values["eyeBlinkLeft"] + 0.4
    stamps = [f.t_capture_ns for f in frames]
    assert stamps == sorted(stamps)
    assert driver.tracker.times.detections == 1  # tracked after the first frame


def test_loop_starts_the_file_over(video):
    with WebcamDriver(str(video), loop=True, pace=False) as driver:
        frames = [driver.read() for _ in range(12)]
    assert all(f is not None and f.values["mouthSmileLeft"] > 0.6 for f in frames)


def test_every_frame_carries_the_head_pose(video):
    with WebcamDriver(str(video), pace=False) as driver:
        poses = []
        for _ in range(6):
            frame = driver.read()
            assert frame is not None
            poses.append(frame.pose)
    for pose in poses:
        assert pose is not None
        yaw, pitch, roll = np.degrees(pose.head_euler())
        assert max(abs(yaw), abs(pitch), abs(roll)) < 30  # she faces the camera
        assert -1.5 < pose.head_position[2] < -0.2  # in front of it, at arm's length or so
    # The photo drifts right 3 px a frame: the head's x follows, to the image's right (+x).
    assert poses[-1].head_position[0] > poses[0].head_position[0]


def test_lost_face_holds_then_eases_to_neutral_then_ends(tmp_path):
    clip = astronaut_video(tmp_path / "lost.avi", n=40, blank_after=4)
    with WebcamDriver(str(clip), hold_s=0.2, ease_s=0.3) as driver:
        frames, turns = [], []
        for frame in driver:
            frames.append(frame)
            turns.append(angle_between(frame.pose.head_rotation, IDENTITY))
    smiles = [f.values["mouthSmileLeft"] for f in frames]
    assert min(smiles[:4]) > 0.6
    held = smiles[4:]
    assert held[0] == smiles[3]  # held, not dropped
    assert all(a >= b for a, b in zip(held, held[1:], strict=False))  # easing down, never up
    assert smiles[-1] == 0 and max(frames[-1].values.values()) == 0  # ended at neutral
    assert len(frames) < 40  # nothing more once neutral was published
    assert turns[3] > 0.01 and turns[-1] < 1e-6  # the head held, then turned back to rest with the weights


def test_calibration_captures_neutral_then_rescales(tmp_path):
    clip = astronaut_video(tmp_path / "neutral.avi", n=CALIBRATION_FRAMES + 4)
    saved = tmp_path / "neutral.json"
    with WebcamDriver(str(clip), calibrate=True, calibration_path=saved, pace=False) as driver:
        frames = list(driver)
    # Nothing is published while calibrating; the frame that completes it is the first, already rescaled.
    assert len(frames) == 5
    # Her smile is her rest face here: after calibration it reads (about) neutral; so does her pose, but for the
    # drift: the photo has moved on some 50 px since the middle of the calibration, and a flat picture moved
    # sideways looks to a pinhole camera like a head turned by the angle of its ray (about 5° here).
    assert max(f.values["mouthSmileLeft"] for f in frames) < 0.2
    pose = frames[-1].pose
    assert pose is not None and angle_between(pose.head_rotation, IDENTITY) < math.radians(8)
    assert abs(pose.head_position[1]) < 0.02
    rest = NeutralCalibration.load(saved).rest
    assert rest[INDEX["mouthSmileLeft"]] > 0.6
    # A later run reads the saved file instead of calibrating again: its first frame (from a fresh detection,
    # so a little off the tracked rest) reads near neutral rather than the raw 0.9.
    with WebcamDriver(str(clip), calibration_path=saved, pace=False) as driver:
        first = driver.read()
    assert first is not None and first.values["mouthSmileLeft"] < 0.35


def _receive_while(sub: zmq.Socket, running) -> list[RawFrame]:
    """Frames arriving on ``sub`` while ``running()`` holds and briefly after. The SUB must be serviced all along:
    ZeroMQ attaches a connecting publisher (and sends it the subscription) only inside the SUB's own calls."""
    received = []
    quiet_since = None
    while running() or quiet_since is None or time.monotonic() - quiet_since < 0.5:
        if sub.poll(50):
            received.append(RawFrame.from_bytes(sub.recv()))
        elif not running() and quiet_since is None:
            quiet_since = time.monotonic()
    return received


@pytest.fixture
def subscriber(tmp_path):
    """A real ZeroMQ SUB bound where the daemon's input would be; yields (endpoint, socket)."""
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    endpoint = f"ipc://{tmp_path}/input.sock"
    sub.bind(endpoint)
    yield endpoint, sub
    sub.close(linger=0)
    ctx.term()


def test_publishes_through_the_real_host_to_a_zmq_subscriber(video, subscriber):
    endpoint, sub = subscriber
    host = Host(WebcamDriver(str(video)),
                HostConfig(input_endpoint=endpoint, control_endpoint=None, source_id="webcam-test"))
    thread = threading.Thread(target=host.run, args=(threading.Event(),))
    thread.start()
    deadline = time.monotonic() + 30
    received = _receive_while(sub, lambda: thread.is_alive() and time.monotonic() < deadline)
    thread.join(timeout=5)
    assert not thread.is_alive()
    assert host.stats.frames_sent == 8
    assert len(received) >= 6  # 8 frames; the first may beat the connection
    assert all(f.source == "webcam-test" for f in received)
    assert [f.seq for f in received] == sorted(f.seq for f in received)
    frame = received[-1]
    assert frame.mask == mask_of(WEBCAM_CHANNELS)
    assert frame.weights[INDEX["mouthSmileLeft"]] > 0.6 and frame.weights[INDEX["tongueOut"]] == 0
    assert all(f.pose is not None for f in received)  # the head and eye pose travel with the weights
    assert -1.5 < frame.pose.head_position[2] < -0.2


def test_onmodel_drive_webcam_cli_in_its_own_process(video, subscriber):
    endpoint, sub = subscriber
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.Popen([ONMODEL, "drive", "webcam", "--source", str(video), "--input", endpoint,
                             "--control", "", "--source-id", "cam"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        received = _receive_while(sub, lambda: proc.poll() is None and time.monotonic() < deadline)
        _, stderr = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert len(received) >= 6 and received[-1].source == "cam"
    assert np.all(received[-1].weights[[INDEX["mouthSmileLeft"], INDEX["mouthSmileRight"]]] > 0.6)


def test_cli_says_what_is_wrong_with_a_bad_source(tmp_path):
    proc = subprocess.run([ONMODEL, "drive", "webcam", "--source", str(tmp_path / "x.avi")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "no such video file" in proc.stderr and "Traceback" not in proc.stderr


def test_a_live_source_that_stops_is_unplugged_not_ended(video):
    # A stream (here the file read as one) that stops delivering frames is a DeviceError, so the host retries it.
    with WebcamDriver(Source("stream", str(video))) as driver:
        with pytest.raises(DeviceError, match="stopped delivering frames"):
            for _ in range(20):
                driver.read()
