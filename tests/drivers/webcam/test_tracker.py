"""Tracking between frames: the detector runs only when there is no face to follow."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.drivers.webcam.models import load_face_models
from onmodel.drivers.webcam.tracker import FaceTracker
from onmodel.schema import INDEX
from tests.drivers.webcam.helpers import astronaut, on_canvas

BLANK = np.full((480, 640, 3), 90, np.uint8)


@pytest.fixture(scope="module")
def models():
    return load_face_models()


def test_detects_once_then_follows_the_moving_face(models):
    tracker = FaceTracker(models)
    estimates = [tracker.process(on_canvas(astronaut(), dx=40 + 6 * i)) for i in range(6)]
    assert all(e is not None for e in estimates)
    assert [e.detected for e in estimates] == [True] + [False] * 5
    assert tracker.times.detections == 1
    # The mesh moves with the face, and the smile is read on every frame.
    xs = [e.mesh.points[:, 0].mean() for e in estimates]
    np.testing.assert_allclose(np.diff(xs), 6, atol=1.5)
    assert min(e.weights[INDEX["mouthSmileLeft"]] for e in estimates) > 0.6
    assert tracker.times.detect == 0 and tracker.times.landmarks > 0 and tracker.times.blendshapes > 0


def test_lost_face_returns_none_and_is_detected_again(models):
    tracker = FaceTracker(models)
    assert tracker.process(on_canvas(astronaut())) is not None
    assert tracker.tracking
    assert tracker.process(BLANK) is None
    assert not tracker.tracking
    back = tracker.process(on_canvas(astronaut(), dx=120))
    assert back is not None and back.detected


def test_a_jump_too_far_for_the_crop_is_recovered_in_the_same_frame(models):
    tracker = FaceTracker(models)
    assert tracker.process(on_canvas(astronaut(), dx=-150)) is not None
    jumped = tracker.process(on_canvas(astronaut(), dx=250))
    assert jumped is not None and jumped.detected
    assert tracker.times.detections == 2
