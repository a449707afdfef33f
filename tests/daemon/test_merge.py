"""Merging: per-channel latest wins with priority, stale hold/ease, the source cap, sequence gaps."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.daemon.config import MergeConfig
from onmodel.daemon.merge import Merger, mask_to_bool
from onmodel.schema import ALL_CHANNELS_MASK, INDEX, mask_of

MS = 1_000_000


def face(**values: float) -> np.ndarray:
    x = np.zeros(52, np.float32)
    for name, v in values.items():
        x[INDEX[name]] = v
    return x


def test_mask_to_bool_matches_the_bits() -> None:
    m = mask_of(["eyeBlinkLeft", "tongueOut"])
    assert list(np.flatnonzero(mask_to_bool(m))) == [0, 51]
    assert mask_to_bool(ALL_CHANNELS_MASK).all()


def test_each_source_drives_only_its_masked_channels() -> None:
    m = Merger(MergeConfig())
    m.update("cam", np.full(52, 0.2, np.float32), ALL_CHANNELS_MASK, 0, 0)
    m.update("pad", face(jawOpen=0.9, browInnerUp=0.7), mask_of(["jawOpen"]), 0, 1 * MS)
    out, mask = m.merged(2 * MS)
    assert out[INDEX["jawOpen"]] == pytest.approx(0.9)
    assert out[INDEX["browInnerUp"]] == pytest.approx(0.2)  # outside pad's mask: its 0.7 is ignored
    assert mask == ALL_CHANNELS_MASK


def test_latest_wins_between_equal_priorities_and_priority_beats_recency() -> None:
    m = Merger(MergeConfig(priorities={"pad": 5}))
    jaw = mask_of(["jawOpen"])
    m.update("pad", face(jawOpen=0.9), jaw, 0, 0)
    m.update("cam", face(jawOpen=0.1), jaw, 0, 1 * MS)
    m.update("midi", face(jawOpen=0.3), jaw, 0, 2 * MS)
    assert m.merged(3 * MS)[0][INDEX["jawOpen"]] == pytest.approx(0.9)  # priority 5 wins though oldest
    m2 = Merger(MergeConfig())
    m2.update("a", face(jawOpen=0.1), jaw, 0, 0)
    m2.update("b", face(jawOpen=0.3), jaw, 0, 1 * MS)
    assert m2.merged(2 * MS)[0][INDEX["jawOpen"]] == pytest.approx(0.3)
    m2.update("a", face(jawOpen=0.5), jaw, 1, 3 * MS)
    assert m2.merged(4 * MS)[0][INDEX["jawOpen"]] == pytest.approx(0.5)


def test_stale_source_eases_to_neutral_then_is_forgotten_and_live_beats_stale() -> None:
    m = Merger(MergeConfig(stale_timeout_s=0.1, stale_policy="ease", ease_s=0.2, priorities={"pad": 9}))
    jaw = mask_of(["jawOpen"])
    m.update("pad", face(jawOpen=0.8), jaw, 0, 0)
    assert m.merged(50 * MS)[0][INDEX["jawOpen"]] == pytest.approx(0.8)
    assert not m.easing(50 * MS) and m.easing(150 * MS)
    assert m.merged(200 * MS)[0][INDEX["jawOpen"]] == pytest.approx(0.4)  # half-way through the ease
    m.update("cam", face(jawOpen=0.1), jaw, 0, 210 * MS)
    assert m.merged(220 * MS)[0][INDEX["jawOpen"]] == pytest.approx(0.1)  # a live low-priority source wins
    m.merged(400 * MS)  # pad fully eased: forgotten; cam (stale too, still easing) left
    assert "pad" not in m and "cam" in m


def test_stale_source_holds_when_configured() -> None:
    m = Merger(MergeConfig(stale_timeout_s=0.1, stale_policy="hold"))
    m.update("pad", face(jawOpen=0.8), mask_of(["jawOpen"]), 0, 0)
    assert m.merged(10_000 * MS)[0][INDEX["jawOpen"]] == pytest.approx(0.8)
    assert not m.easing(10_000 * MS)
    assert m.report(10_000 * MS)["pad"]["stale"] is True


def test_source_cap_evicts_stale_sources_first_and_refuses_when_all_live() -> None:
    m = Merger(MergeConfig(max_sources=2, stale_timeout_s=0.1))
    assert m.update("a", face(), 1, 0, 0) and m.update("b", face(), 1, 0, 40 * MS)
    assert not m.update("c", face(), 1, 0, 50 * MS)  # both live at 50 ms: refused
    m.update("b", face(), 1, 1, 120 * MS)
    assert m.update("c", face(), 1, 0, 130 * MS)  # a is stale by now: evicted for c
    assert "a" not in m and len(m) == 2
    assert not m.update("d", face(), 1, 0, 140 * MS)  # b and c both live: d refused
    assert "d" not in m


def test_sequence_gaps_count_as_lost_and_superseded_frames_are_counted() -> None:
    m = Merger(MergeConfig())
    m.update("cam", face(), 1, 0, 0)
    m.update("cam", face(), 1, 5, 1 * MS)  # 1..4 never arrived
    m.update("cam", face(), 1, 8, 2 * MS, received=3)  # 6 and 7 arrived but were superseded by 8
    m.update("cam", face(), 1, 0, 3 * MS)  # a restarted driver: no error, no loss
    r = m.report(4 * MS)["cam"]
    assert r["lost"] == 4 and r["superseded"] == 2 and r["frames_in"] == 6


def test_forgotten_sources_keep_their_counts_so_the_totals_add_up() -> None:
    m = Merger(MergeConfig(max_sources=2, stale_timeout_s=0.1, stale_policy="ease", ease_s=0.1))
    m.update("eased", face(), 1, 0, 0, received=4)  # 3 superseded
    m.update("evicted", face(), 1, 3, 10 * MS, received=2)  # 1 superseded
    m.update("evicted", face(), 1, 6, 20 * MS)  # 4 and 5 lost
    m.merged(205 * MS)  # "eased" is past its ease: forgotten; "evicted" still easing
    assert "eased" not in m and m.forgotten == {"sources": 1, "frames_in": 4, "lost": 0, "superseded": 3}
    m.update("kept", face(), 1, 0, 210 * MS)
    assert m.update("new", face(), 1, 0, 215 * MS, received=3)  # "evicted" is stale: evicted for "new"
    assert "evicted" not in m
    assert m.forgotten == {"sources": 2, "frames_in": 7, "lost": 2, "superseded": 4}
    live = m.report(216 * MS)
    assert sum(s["superseded"] for s in live.values()) + m.forgotten["superseded"] == 3 + 1 + 2


def test_the_merged_set_mask_is_the_union_of_what_the_winning_sources_set() -> None:
    """A channel is set when the source that wins it sets it: a held studio slider over a webcam's full face."""
    m = Merger(MergeConfig(priorities={"studio": 10}))
    jaw, smile = mask_of(["jawOpen"]), mask_of(["mouthSmileLeft"])
    m.update("webcam", np.full(52, 0.2, np.float32), ALL_CHANNELS_MASK, 0, 0, set_mask=0)
    m.update("studio", face(jawOpen=0.62), jaw, 0, 1 * MS, set_mask=jaw)
    m.update("midi", face(mouthSmileLeft=0.86), smile, 0, 2 * MS, set_mask=smile)
    out, mask, set_mask = m.merged_with_intent(3 * MS)
    assert set_mask == jaw | smile and mask == ALL_CHANNELS_MASK
    assert out[INDEX["jawOpen"]] == pytest.approx(0.62)
    # the webcam sends a newer frame: it wins mouthSmileLeft over midi (equal priority, most recent), which turns
    # estimated; the studio's priority keeps jawOpen set
    m.update("webcam", np.full(52, 0.3, np.float32), ALL_CHANNELS_MASK, 1, 4 * MS, set_mask=0)
    assert m.merged_with_intent(5 * MS)[2] == jaw


def test_a_source_that_does_not_say_is_estimated_beside_one_that_does_and_unknown_alone() -> None:
    m = Merger(MergeConfig())
    jaw = mask_of(["jawOpen"])
    m.update("old-replay", np.full(52, 0.2, np.float32), ALL_CHANNELS_MASK, 0, 0)  # set_mask None: an older driver
    assert m.merged_with_intent(1 * MS)[2] is None
    m.update("pad", face(jawOpen=0.5), jaw, 0, 2 * MS, set_mask=jaw)
    assert m.merged_with_intent(3 * MS)[2] == jaw
    m.update("pad", face(jawOpen=0.5), jaw, 1, 4 * MS, set_mask=0)  # a source may change what it sets
    assert m.merged_with_intent(5 * MS)[2] == 0
    # set bits outside a source's mask mean nothing
    m2 = Merger(MergeConfig())
    m2.update("pad", face(jawOpen=0.5), jaw, 0, 0, set_mask=ALL_CHANNELS_MASK)
    assert m2.merged_with_intent(1 * MS)[2] == jaw
