"""Head pose closed through the rig renderer: render the ICT head turned by known angles, estimate them back.

The renderer turns the head in the rig's frame, which is the pose frame (+x the subject's left, +y up, +z out of the
face), so a render's (yaw, pitch, roll) is the truth the estimator must find: within 5° (median) over a ±30° sweep of
each axis, with every turn on the right side, and the other two axes left near zero. The estimator runs on the
tracked pass (as on every frame of a video but the first), through the pinhole camera the renderer uses.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from onmodel.drivers.webcam.models import load_face_models
from onmodel.drivers.webcam.pose import PoseEstimator, focal_fov
from onmodel.drivers.webcam.tracker import FaceTracker
from onmodel.pose import quaternion_from_euler, rotation_matrix
from onmodel.schema import N_CHANNELS

SIZE = (320, 240)  # small: the face fills the frame, and the software rasteriser stays quick
YFOV_DEG = 24.0  # the renderer's default camera
AXES = ("yaw", "pitch", "roll")
SWEEP_DEG = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)
TOLERANCE_DEG = 5.0
#: A turn about one axis may leak into the others this much (the canonical face is not the ICT head).
CROSSTALK_DEG = 5.0


@pytest.fixture(scope="module")
def renderer():
    try:
        from onmodel.viewer.render import Renderer

        r = Renderer(width=SIZE[0], height=SIZE[1], yfov_deg=YFOV_DEG)
        r.render(np.zeros(N_CHANNELS, np.float32))
    except Exception as err:  # no pyrender, no EGL, no rig: the loop cannot close here
        pytest.skip(f"rig renderer unavailable ({type(err).__name__}: {err})")
    yield r
    r.close()


@pytest.fixture(scope="module")
def models():
    return load_face_models()


@pytest.fixture(scope="module")
def sweep(renderer, models):
    """Every axis swept: {axis: (truth (n,), estimates (n, 3)) in degrees}."""
    tracker = FaceTracker(models)
    estimator = PoseEstimator(models.geometry, fov_deg=focal_fov(SIZE, YFOV_DEG))
    neutral = np.zeros(N_CHANNELS, np.float32)
    out = {}
    for axis, name in enumerate(AXES):
        estimates = []
        for deg in SWEEP_DEG:
            angles = [0.0, 0.0, 0.0]
            angles[axis] = math.radians(deg)
            frame = cv2.cvtColor(renderer.render(neutral, rotation_matrix(quaternion_from_euler(*angles))),
                                 cv2.COLOR_RGB2BGR)
            tracker.reset()
            estimator.reset()
            assert tracker.process(frame) is not None, f"no face found with {name} {deg}°"
            face = tracker.process(frame)
            assert face is not None, f"face lost on the tracked pass with {name} {deg}°"
            pose = estimator.estimate(face.mesh.points, SIZE)
            estimates.append(np.degrees(pose.head_euler()))
        out[name] = (np.array(SWEEP_DEG), np.array(estimates))
    return out


@pytest.mark.parametrize("axis", AXES)
def test_head_turns_are_estimated_within_tolerance(sweep, axis):
    truth, estimates = sweep[axis]
    k = AXES.index(axis)
    error = np.abs(estimates[:, k] - truth)
    report = (f"{axis}: truth {truth.tolist()}, estimated {np.round(estimates[:, k], 1).tolist()}, "
              f"error median {np.median(error):.2f}° max {error.max():.2f}°")
    print(report)  # the figures, with -s
    assert np.median(error) <= TOLERANCE_DEG, report
    turned = truth != 0
    assert np.all(np.sign(estimates[turned, k]) == np.sign(truth[turned])), report
    others = np.delete(estimates, k, axis=1)
    assert np.median(np.abs(others)) <= CROSSTALK_DEG, f"{axis} leaks: {np.round(others, 1).tolist()}"


def test_head_position_is_in_front_of_the_camera(renderer, models):
    """The fitted head sits about where the renderer's camera sees the rig: straight ahead, half a metre or so."""
    tracker = FaceTracker(models)
    estimator = PoseEstimator(models.geometry, fov_deg=focal_fov(SIZE, YFOV_DEG))
    frame = cv2.cvtColor(renderer.render(np.zeros(N_CHANNELS, np.float32)), cv2.COLOR_RGB2BGR)
    tracker.process(frame)
    face = tracker.process(frame)
    assert face is not None
    x, y, z = estimator.estimate(face.mesh.points, SIZE).head_position
    distance = (renderer.eye[2] - renderer.pivot[2]) / 100.0  # the rig is in centimetres
    assert -1.5 * distance < z < -0.6 * distance
    assert abs(x) < 0.05 and abs(y) < 0.05
