"""Face-lost handling: hold the last face, ease it to rest, publish rest once, resume on the face's return."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onmodel.drivers.webcam.facelost import FaceLostHold, FaceState, smoothstep
from onmodel.pose import IDENTITY, Pose, angle_between

TURNED = Pose.from_euler((0.6, -0.2, 0.1), left_eye=(0.3, 0.1, 0.0), right_eye=(0.3, 0.1, 0.0),
                         head_position=(0.02, -0.01, -0.5))
FACE = FaceState(np.full(52, 0.8, np.float32), TURNED)


def test_smoothstep_ends_and_middle():
    assert smoothstep(-1) == 0 and smoothstep(0) == 0 and smoothstep(0.5) == 0.5 and smoothstep(2) == 1


def test_nothing_to_publish_before_a_face_is_seen():
    assert FaceLostHold().update(None, 0.0) is None


def test_hold_then_ease_then_neutral_once_then_quiet():
    hold = FaceLostHold(hold_s=0.5, ease_s=1.0)
    assert hold.update(FACE, 0.0) is FACE
    assert not hold.lost
    assert hold.update(None, 1.0) is FACE  # lost at t=1
    assert hold.lost
    assert hold.update(None, 1.4) is FACE  # still within the hold
    eased = [hold.update(None, t) for t in (1.6, 2.0, 2.4)]
    weights = [e.weights[0] for e in eased]
    assert 0.8 > weights[0] > weights[1] > weights[2] > 0
    assert weights[1] == pytest.approx(0.4)  # half way through the ease
    # The head and eyes turn back along with it, half way at half time; the head stays where it was.
    turn = angle_between(TURNED.head_rotation, IDENTITY)
    assert angle_between(eased[1].pose.head_rotation, IDENTITY) == pytest.approx(turn / 2)
    assert angle_between(eased[1].pose.left_eye, IDENTITY) < angle_between(TURNED.left_eye, IDENTITY)
    assert eased[1].pose.head_position == TURNED.head_position
    rest = hold.update(None, 2.5)
    np.testing.assert_array_equal(rest.weights, np.zeros(52))
    assert rest.pose == Pose()  # the rest pose, which lets go of the head
    assert hold.update(None, 3.0) is None


def test_face_back_publishes_it_at_once():
    hold = FaceLostHold(hold_s=0.1, ease_s=0.1)
    hold.update(FACE, 0.0)
    hold.update(None, 0.1)
    hold.update(None, 0.15)
    back = FaceState(np.full(52, 0.3, np.float32), Pose.from_euler((-0.2, 0.0, 0.0)))
    assert hold.update(back, 0.2) is back
    assert not hold.lost
    assert hold.update(None, 0.25) is back  # a new loss starts a new hold


def test_ease_takes_the_shorter_way_round():
    """A quaternion and its negation are one rotation: easing must not spin the long way round."""
    q = TURNED.head_rotation
    flipped = FaceState(FACE.weights, Pose(tuple(-v for v in q)))  # type: ignore[arg-type]
    half = flipped.toward_rest(0.5).pose.head_rotation
    assert angle_between(half, IDENTITY) == pytest.approx(angle_between(q, IDENTITY) / 2)
    assert angle_between(half, IDENTITY) < math.pi / 2


def test_negative_times_are_refused():
    with pytest.raises(ValueError):
        FaceLostHold(hold_s=-1)
