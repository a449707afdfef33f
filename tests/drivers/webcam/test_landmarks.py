"""The 478-point mesh in LiteRT, against MediaPipe's own landmarks for the same images."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onmodel.drivers.webcam.detector import FaceDetector
from onmodel.drivers.webcam.landmarks import LandmarkModel
from onmodel.drivers.webcam.models import load_face_models
from onmodel.drivers.webcam.roi import Roi, eye_line_angle, roi_around
from tests.drivers.webcam.helpers import VARIANTS, astronaut, reference_landmarks_px


@pytest.fixture(scope="module")
def models():
    return load_face_models()


def test_crop_matrix_maps_the_crop_onto_the_rotated_rectangle():
    roi = Roi(cx=100, cy=50, width=40, height=20, angle=math.pi / 2)
    m = roi.crop_to_image(256)
    apply = lambda u, v: m @ [u, v, 1]  # noqa: E731
    np.testing.assert_allclose(apply(128, 128), [100, 50])
    # Turned a quarter clockwise on screen: the crop's +x runs down the image, its +y to the left.
    np.testing.assert_allclose(apply(256, 128), [100, 70])
    np.testing.assert_allclose(apply(128, 256), [90, 50])


def test_eye_line_angle_levels_a_tilted_face():
    assert eye_line_angle(np.array([0, 0]), np.array([10, 0])) == 0
    # Right side lower on screen (y down) → turn clockwise (positive), as MediaPipe's rect rotation.
    assert eye_line_angle(np.array([0, 0]), np.array([10, 10])) == pytest.approx(math.pi / 4)
    roi = roi_around(np.array([[0, 0], [10, 20]]), np.array([0, 0]), np.array([1, 0]), square=True)
    assert (roi.cx, roi.cy, roi.width, roi.height) == (5, 10, 30, 30)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_mesh_matches_mediapipe(models, variant):
    image = astronaut(variant)
    roi = FaceDetector(models.detector).detect(image)[0].roi()
    mesh = LandmarkModel(models.landmarks).run(image, roi)
    assert mesh.points.shape == (478, 3)
    assert mesh.presence > 0.9
    error = np.linalg.norm(mesh.points[:, :2] - reference_landmarks_px(variant), axis=1)
    assert error.mean() < 0.5 and error.max() < 2.0  # pixels on a 512-pixel photo


def test_tracking_crop_from_the_mesh_still_holds_the_face(models):
    image = astronaut()
    net = LandmarkModel(models.landmarks)
    first = net.run(image, FaceDetector(models.detector).detect(image)[0].roi())
    roi = first.next_roi()
    assert roi.width == roi.height
    second = net.run(image, roi)
    assert second.presence > 0.9
    assert np.linalg.norm(second.points[:, :2] - first.points[:, :2], axis=1).mean() < 2.0


def test_presence_is_low_without_a_face(models):
    noise = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    mesh = LandmarkModel(models.landmarks).run(noise, Roi(320, 240, 200, 200))
    assert mesh.presence < 0.5
