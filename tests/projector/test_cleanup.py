"""Cleaning up a whole take with pins over frame ranges: the one path `onmodel project` and the studio share."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.errors import ConfigError
from onmodel.paths import bundled_takes
from onmodel.pins import parse_take_pins
from onmodel.projector.cleanup import pins_by_frames, project_take
from onmodel.projector.manifold import Manifold
from onmodel.schema import INDEX
from onmodel.takes import read_take


@pytest.fixture(scope="module")
def manifold() -> Manifold:
    return Manifold.load()


@pytest.fixture(scope="module")
def weights() -> np.ndarray:
    return read_take(bundled_takes()[0]).weights[:600]


def test_without_pins_it_is_one_call_on_the_whole_take(manifold, weights):
    got = project_take(manifold, weights)
    expected = manifold.project_with_distance(weights)
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)


def test_every_frame_is_in_one_group_under_the_pins_that_hold_there():
    pins = parse_take_pins(["browInnerUp=0.5", "jawOpen=0.3@10-19", "jawOpen=0.6@15-24", "mouthClose=0.1@15"])
    groups = pins_by_frames(pins, 40)
    assert sorted(np.concatenate([f for _, f in groups]).tolist()) == list(range(40))
    held = {int(i): p for p, frames in groups for i in frames}
    assert held[0] == held[39] == {"browInnerUp": 0.5}
    assert held[12] == {"browInnerUp": 0.5, "jawOpen": 0.3}
    assert held[15] == {"browInnerUp": 0.5, "jawOpen": 0.6, "mouthClose": 0.1}  # the later pin of jawOpen holds
    assert held[16] == held[24] == {"browInnerUp": 0.5, "jawOpen": 0.6}
    assert held[0] is not held[12] and len(groups) == 4  # frames 0-9 and 25-39 share one projection


def test_ranged_pins_hold_in_their_frames_and_nowhere_else(manifold, weights):
    pins = parse_take_pins(["jawOpen=0.3@100-199", "jawOpen=0.6@150-249"])
    corrected, before, after = project_take(manifold, weights, pins)
    j = INDEX["jawOpen"]
    assert np.all(corrected[100:150, j] == np.float32(0.3)) and np.all(corrected[150:250, j] == np.float32(0.6))
    plain = manifold.project_with_distance(weights)
    outside = np.r_[0:100, 250:600]
    np.testing.assert_allclose(corrected[outside], plain[0][outside], atol=1e-6)
    np.testing.assert_allclose(before, plain[1], atol=1e-6)  # the raw take's distance does not depend on pins
    inside = manifold.project_with_distance(weights[100:150], pins={"jawOpen": 0.3})
    np.testing.assert_allclose(corrected[100:150], inside[0], atol=1e-6)
    np.testing.assert_allclose(after[100:150], inside[2], atol=1e-6)


def test_a_face_pinned_whole_is_kept_as_it_is(manifold, weights):
    face = np.clip(weights[300] + 0.2, 0, 1)
    pins = parse_take_pins([f"{name}={float(face[i])!r}@40-44" for name, i in INDEX.items()])
    corrected, _, after = project_take(manifold, weights, pins)
    np.testing.assert_array_equal(corrected[40:45], np.tile(face.astype(np.float32), (5, 1)))
    np.testing.assert_allclose(after[40], manifold.distance(face), atol=1e-6)


def test_a_pin_past_the_end_is_refused_naming_it(manifold, weights):
    with pytest.raises(ConfigError, match="jawOpen=0.3@590-600.*600 frames, 0..599"):
        project_take(manifold, weights, parse_take_pins(["jawOpen=0.3@590-600"]))
