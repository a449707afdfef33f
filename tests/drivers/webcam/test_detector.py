"""BlazeFace in LiteRT: anchors, suppression, and real detections on the astronaut photo."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.drivers.webcam.detector import FaceDetector, ssd_anchor_centres, weighted_nms
from onmodel.drivers.webcam.models import load_face_models
from tests.drivers.webcam.helpers import astronaut, on_canvas, reference_landmarks_px


@pytest.fixture(scope="module")
def detector() -> FaceDetector:
    return FaceDetector(load_face_models().detector)


def test_anchors_follow_the_short_range_layout():
    a = ssd_anchor_centres()
    assert a.shape == (896, 2)
    # Stride 8: a 16×16 grid, two anchors per cell, row by row; then stride 16: 8×8 with six per cell.
    np.testing.assert_allclose(a[0], a[1])
    np.testing.assert_allclose(a[0], [0.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[2], [1.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[32], [0.5 / 16, 1.5 / 16])
    np.testing.assert_allclose(a[512:518], np.tile([0.5 / 8, 0.5 / 8], (6, 1)))
    np.testing.assert_allclose(a[-1], [7.5 / 8, 7.5 / 8])
    assert ((a > 0) & (a < 1)).all()


def test_weighted_nms_merges_overlaps_and_keeps_separate_faces():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.6, 0.8])
    kps = np.zeros((3, 6, 2))
    kps[1] += 5.0
    out = weighted_nms(scores, boxes, kps)
    assert [round(s, 2) for s, _, _ in out] == [0.9, 0.8]
    score, box, kp = out[0]
    np.testing.assert_allclose(box, [0.4, 0, 10.4, 10])  # 0.6 and 0.4 of the way
    np.testing.assert_allclose(kp, np.full((6, 2), 2.0))
    np.testing.assert_allclose(out[1][1], boxes[2])


def test_finds_the_astronaut_with_her_eyes_in_place(detector):
    faces = detector.detect(astronaut())
    assert len(faces) == 1
    face = faces[0]
    assert face.score > 0.8
    mesh = reference_landmarks_px("upright")
    # The box covers the middle of MediaPipe's own mesh, and the eye keypoints sit near the mesh's eye centres.
    x0, y0, x1, y1 = face.box
    cx, cy = mesh.mean(axis=0)
    assert x0 < cx < x1 and y0 < cy < y1
    right_eye, left_eye = mesh[[33, 133]].mean(axis=0), mesh[[263, 362]].mean(axis=0)
    assert np.linalg.norm(face.keypoints[0] - right_eye) < 10
    assert np.linalg.norm(face.keypoints[1] - left_eye) < 10
    assert face.keypoints[0][0] < face.keypoints[1][0]  # the subject's right eye is on the image's left


def test_letterboxing_maps_back_to_frame_pixels(detector):
    # The same face pasted 100 px right on a 640×480 frame (letterboxed, at another scale) is found 100 px right;
    # a wrong letterbox offset would be off by 16 input pixels, 80 frame pixels.
    here = detector.detect(astronaut())[0]
    there = detector.detect(on_canvas(astronaut(), dx=100, dy=0))[0]
    np.testing.assert_allclose(there.box - here.box, [100, 0, 100, 0], atol=10)


def test_no_face_in_a_blank_frame(detector):
    assert detector.detect(np.full((480, 640, 3), 90, np.uint8)) == []
