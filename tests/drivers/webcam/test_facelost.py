"""Face-lost handling: hold the last weights, ease to neutral, publish neutral once, resume on the face's return."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.drivers.webcam.facelost import FaceLostHold, smoothstep

FACE = np.full(52, 0.8, np.float32)


def test_smoothstep_ends_and_middle():
    assert smoothstep(-1) == 0 and smoothstep(0) == 0 and smoothstep(0.5) == 0.5 and smoothstep(2) == 1


def test_nothing_to_publish_before_a_face_is_seen():
    assert FaceLostHold().update(None, 0.0) is None


def test_hold_then_ease_then_neutral_once_then_quiet():
    hold = FaceLostHold(hold_s=0.5, ease_s=1.0)
    np.testing.assert_array_equal(hold.update(FACE, 0.0), FACE)
    assert not hold.lost
    np.testing.assert_array_equal(hold.update(None, 1.0), FACE)  # lost at t=1
    assert hold.lost
    np.testing.assert_array_equal(hold.update(None, 1.4), FACE)  # still within the hold
    eased = [hold.update(None, t)[0] for t in (1.6, 2.0, 2.4)]
    assert 0.8 > eased[0] > eased[1] > eased[2] > 0
    assert eased[1] == pytest.approx(0.4)  # half way through the ease
    np.testing.assert_array_equal(hold.update(None, 2.5), np.zeros(52))
    assert hold.update(None, 3.0) is None


def test_face_back_publishes_it_at_once():
    hold = FaceLostHold(hold_s=0.1, ease_s=0.1)
    hold.update(FACE, 0.0)
    hold.update(None, 0.1)
    hold.update(None, 0.15)
    back = np.full(52, 0.3, np.float32)
    np.testing.assert_array_equal(hold.update(back, 0.2), back)
    assert not hold.lost
    np.testing.assert_array_equal(hold.update(None, 0.25), back)  # a new loss starts a new hold


def test_negative_times_are_refused():
    with pytest.raises(ValueError):
        FaceLostHold(hold_s=-1)
