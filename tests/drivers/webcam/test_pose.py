"""Head pose closed through the rig renderer: render the ICT head turned by known angles, estimate them back.

The renderer turns the head in the rig's frame, which is the pose frame (+x the subject's left, +y up, +z out of the
face), so a render's (yaw, pitch, roll) is the truth the estimator must find: within 5° (median) over a ±30° sweep of
each axis, with every turn on the right side, and the other two axes left near zero. The estimator runs on the
tracked pass (as on every frame of a video but the first), through the pinhole camera the renderer uses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onmodel.drivers.webcam.models import load_face_models
from onmodel.drivers.webcam.pose import PoseEstimator
from onmodel.drivers.webcam.rest_pose import RestPose
from onmodel.drivers.webcam.tracker import FaceTracker
from onmodel.pose import Pose, angle_between, quaternion_from_euler, rotation_matrix
from onmodel.schema import INDEX
from tests.drivers.webcam.helpers import horizontal_fov, render_bgr, rig_renderer

SIZE = (320, 240)  # small: the face fills the frame, and the software rasteriser stays quick
YFOV_DEG = 24.0  # the renderer's default camera
AXES = ("yaw", "pitch", "roll")
SWEEP_DEG = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)
TOLERANCE_DEG = 5.0
#: A turn about one axis may leak into the others this much (the canonical face is not the ICT head).
CROSSTALK_DEG = 5.0


@pytest.fixture(scope="module")
def renderer():
    yield from rig_renderer(SIZE, yfov_deg=YFOV_DEG)


@pytest.fixture(scope="module")
def models():
    return load_face_models()


@pytest.fixture(scope="module")
def estimate(renderer, models):
    """Render the head with ``weights``, turned by ``rotation`` (3, 3), both eyes by ``eyes`` (3, 3); estimate."""
    tracker = FaceTracker(models)
    estimator = PoseEstimator(models.geometry, fov_deg=horizontal_fov(SIZE, YFOV_DEG))

    def run(rotation: np.ndarray | None = None, eyes: np.ndarray | None = None, **weights: float) -> Pose:
        frame = render_bgr(renderer, rotation, eyes, **weights)
        tracker.reset()
        assert tracker.process(frame) is not None, f"no face found ({weights}, {rotation})"
        face = tracker.process(frame)  # the tracked pass, as on every frame of a video but the first
        assert face is not None, f"face lost on the tracked pass ({weights}, {rotation})"
        return estimator.estimate(face.mesh.points, SIZE)

    return run


def turn(yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    return rotation_matrix(quaternion_from_euler(*np.radians([yaw_deg, pitch_deg, roll_deg])))


@pytest.fixture(scope="module")
def sweep(estimate):
    """Every axis swept: {axis: (truth (n,), estimates (n, 3)) in degrees}."""
    out = {}
    for axis, name in enumerate(AXES):
        estimates = []
        for deg in SWEEP_DEG:
            angles = [0.0, 0.0, 0.0]
            angles[axis] = deg
            estimates.append(np.degrees(estimate(turn(*angles)).head_euler()))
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


def test_head_position_is_in_front_of_the_camera(renderer, estimate):
    """The fitted head sits about where the renderer's camera sees the rig: straight ahead, half a metre or so."""
    x, y, z = estimate().head_position
    distance = (renderer.eye[2] - renderer.pivot[2]) / 100.0  # the rig is in centimetres
    assert -1.5 * distance < z < -0.6 * distance
    assert abs(x) < 0.05 and abs(y) < 0.05


@pytest.mark.parametrize("expression", [{"jawOpen": 1.0}, {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0},
                                        {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0}, {"browInnerUp": 1.0}])
def test_expressions_do_not_turn_the_head(estimate, expression):
    """The fit trusts only landmarks that expressions leave in place: an open jaw or a smile is no nod."""
    still = estimate().head_rotation
    assert math.degrees(angle_between(estimate(**expression).head_rotation, still)) < 3.0


def test_turns_from_a_calibrated_rest_pose_read_as_the_turn(estimate):
    """A camera above the screen: the user at rest is seen pitched down; after calibrating on that rest pose, a
    turn of the head reads as that turn, not as the camera's view of it."""
    rest_turn = turn(pitch_deg=15.0)
    rest = RestPose.from_poses([estimate(rest_turn)])
    for yaw in (-20.0, 20.0):
        yaw_, pitch, roll = np.degrees(rest.apply(estimate(rest_turn @ turn(yaw_deg=yaw))).head_euler())
        assert abs(yaw_ - yaw) <= TOLERANCE_DEG and abs(pitch) <= CROSSTALK_DEG and abs(roll) <= CROSSTALK_DEG


EYE_SWEEP_DEG = (-15.0, -10.0, 10.0, 15.0)


def test_eye_turns_are_read_from_the_iris(estimate):
    """Both eyeballs turned in the render (the head still): each eye's yaw, taken from the rest pose as the driver's
    calibration does (where the iris sits against the corners at rest is the face's own), follows the turn."""
    rest = RestPose.from_poses([estimate()])
    errors = []
    for yaw in EYE_SWEEP_DEG:
        pose = rest.apply(estimate(eyes=turn(yaw_deg=yaw)))
        for eye in pose.eye_euler():
            estimated = math.degrees(eye[0])
            assert np.sign(estimated) == np.sign(yaw), f"eye yaw {yaw}° read as {estimated:.1f}°"
            errors.append(abs(estimated - yaw))
        assert math.degrees(angle_between(pose.head_rotation, rest.apply(estimate()).head_rotation)) < 1.0
    print(f"eye yaw ±15°: error median {np.median(errors):.2f}° max {max(errors):.2f}°")  # the figures, with -s
    assert np.median(errors) <= TOLERANCE_DEG


@pytest.mark.parametrize("pitch, lids", [(-20.0, "eyeLookUp"), (20.0, "eyeLookDown")])
def test_looking_up_and_down_has_the_right_sign(estimate, pitch, lids):
    """The rig's eyeLook shapes move the lids, as lids follow a real eye; the eyeballs turn with them. Up and down
    are weaker than sideways here (an iris looking up slips under the lid), so only the direction is required."""
    rest = RestPose.from_poses([estimate()])
    lid = abs(pitch) / 30.0
    pose = rest.apply(estimate(eyes=turn(pitch_deg=pitch), **{lids + "Left": lid, lids + "Right": lid}))
    for eye in pose.eye_euler():
        assert np.sign(eye[1]) == np.sign(pitch) and abs(math.degrees(eye[1])) > 2.0


def test_a_closed_eye_keeps_its_last_gaze(renderer, models):
    """Behind a closed lid the iris estimate wanders; the tracker keeps each closed eye's last rotation instead."""
    tracker = FaceTracker(models, fov_deg=horizontal_fov(SIZE, YFOV_DEG))
    glance = turn(yaw_deg=12.0)
    opened = render_bgr(renderer, eyes=glance)
    tracker.process(opened)
    seen = tracker.process(opened)
    blink = tracker.process(render_bgr(renderer, eyes=glance, eyeBlinkLeft=1.0, eyeBlinkRight=1.0))
    assert seen is not None and blink is not None
    assert blink.weights[INDEX["eyeBlinkLeft"]] > 0.5 and blink.weights[INDEX["eyeBlinkRight"]] > 0.5
    assert blink.pose.left_eye == seen.pose.left_eye and blink.pose.right_eye == seen.pose.right_eye


@pytest.fixture(scope="module")
def wide_renderer():
    """A wider camera (45° vertical), closer: room to move the head about in the picture."""
    yield from rig_renderer((640, 480), yfov_deg=45.0)


def test_a_head_that_moves_without_turning_reads_no_turn(wide_renderer, models):
    """Off the camera's axis a still head is seen a little from the side: a pinhole fit of the right field of view
    takes that perspective for what it is. (Run on these renders outside the suite, MediaPipe's own transformation
    matrix, which assumes a 63° vertical field of view, read a 6 cm step aside as a 4° turn, 10 cm up as a 6° nod
    and both as 9°; this fit stays within 4.5° of the centred head, and given 63° errs as much the other way.)"""
    size = (640, 480)
    tracker = FaceTracker(models, fov_deg=horizontal_fov(size, 45.0))

    def rotation(offset: tuple[float, float, float] | None) -> tuple[float, float, float, float]:
        frame = render_bgr(wide_renderer, offset=None if offset is None else np.array(offset))
        tracker.reset()
        tracker.process(frame)
        face = tracker.process(frame)
        assert face is not None, f"no face with the head moved by {offset} cm"
        return face.pose.head_rotation

    centred = rotation(None)
    for offset in ((6.0, 0.0, 0.0), (-6.0, 0.0, 0.0), (0.0, 5.0, 0.0), (0.0, -5.0, 0.0), (0.0, 10.0, 0.0),
                   (6.0, 10.0, 0.0)):
        assert math.degrees(angle_between(rotation(offset), centred)) < TOLERANCE_DEG, offset
