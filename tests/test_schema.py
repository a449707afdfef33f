"""The canonical face vector and its name maps."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel import schema


def test_arkit_names_are_the_shapes_a_real_live_link_take_carries() -> None:
    from onmodel.paths import bundled_takes

    # the app's own header, an independent source: the same 52 shapes, PascalCase
    header = bundled_takes()[0].open().readline().strip().split(",")[2:54]
    assert sorted(n[0].lower() + n[1:] for n in header) == sorted(schema.ARKIT_NAMES)
    assert len(set(schema.ARKIT_NAMES)) == len(schema.ARKIT_NAMES)


def test_default_regions_partition_the_vector() -> None:
    sizes = {name: len(chans) for name, chans in schema.DEFAULT_REGIONS.items()}
    assert sizes == {"top": 15, "bottom": 29, "gaze": 8}
    union = [n for chans in schema.DEFAULT_REGIONS.values() for n in chans]
    assert sorted(union) == sorted(schema.ARKIT_NAMES)


def test_livelink_header_order_swaps_left_right_of_jaw_and_mouth() -> None:
    order = schema.LIVELINK_HEADER_ORDER
    assert sorted(order) == sorted(schema.LIVELINK_NAMES.values())
    assert order.index("JawRight") < order.index("JawLeft")
    assert order.index("MouthRight") < order.index("MouthLeft")


def test_bundled_corpus_header_matches_the_livelink_tables() -> None:
    from onmodel.paths import bundled_takes

    for take in bundled_takes():
        header = take.open().readline().strip().split(",")
        assert header[:2] == ["Timecode", "BlendShapeCount"]
        assert tuple(header[2:54]) == schema.LIVELINK_HEADER_ORDER
        assert tuple(header[54:]) == schema.LIVELINK_ANGLE_COLUMNS


def test_mediapipe_names_cover_arkit_but_tongue() -> None:
    assert schema.MEDIAPIPE_NAMES[0] == "_neutral"
    assert set(schema.MEDIAPIPE_NAMES[1:]) == set(schema.ARKIT_NAMES) - {"tongueOut"}


def test_masks_round_trip_and_reject_unknown_names() -> None:
    names = ("jawOpen", "eyeBlinkLeft", "tongueOut")
    mask = schema.mask_of(names)
    assert schema.names_in_mask(mask) == ("eyeBlinkLeft", "jawOpen", "tongueOut")
    assert schema.names_in_mask(schema.ALL_CHANNELS_MASK) == schema.ARKIT_NAMES
    with pytest.raises(ValueError, match="jawopen"):
        schema.index_of("jawopen")


def test_check_face_copies_clips_and_names_what_is_wrong() -> None:
    face = np.full(52, 0.5)
    face[3] = 1.7
    checked = schema.check_face(face)
    assert checked.dtype == np.float32 and checked[3] == 1.0 and face[3] == 1.7
    face[9] = np.nan
    for bad, message in ((face, "non-finite value at channel 9"), ([0.1] * 51, "52 values"), ("smile", "52")):
        with pytest.raises(ValueError, match=message):
            schema.check_face(bad, "weights")
