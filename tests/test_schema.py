"""The canonical face vector and its name maps."""

from __future__ import annotations

import pytest

from onmodel import schema


def test_arkit_names_are_52_unique_camel_case() -> None:
    assert len(schema.ARKIT_NAMES) == schema.N_CHANNELS == 52
    assert len(set(schema.ARKIT_NAMES)) == 52
    assert schema.ARKIT_NAMES[0] == "eyeBlinkLeft" and schema.ARKIT_NAMES[-1] == "tongueOut"
    assert all(n[0].islower() for n in schema.ARKIT_NAMES)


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
    assert schema.ARKIT_NAMES.index("jawLeft") < schema.ARKIT_NAMES.index("jawRight")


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
