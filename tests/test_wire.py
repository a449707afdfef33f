"""The wire protocol: round trips, every ProtocolError reason, and decoding garbage never raises anything else."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onmodel.errors import ProtocolError
from onmodel.pose import Pose
from onmodel.schema import ALL_CHANNELS_MASK, ARKIT_NAMES, mask_of
from onmodel.wire import (
    CORRECTED_BYTES,
    CORRECTED_POSE_BYTES,
    HEADER_BYTES,
    MAX_MESSAGE_BYTES,
    POSE_BYTES,
    RAW_BYTES,
    RAW_POSE_BYTES,
    RAW_SIZES,
    SET_BYTES,
    CorrectedFrame,
    Mode,
    RawFrame,
    decode_source,
    peek_kind,
    raw_batch_checks,
)

W = np.linspace(0, 1, 52, dtype=np.float32)


def raw() -> RawFrame:
    return RawFrame(source="gamepad-1", seq=7, weights=W, mask=mask_of(["jawOpen", "browInnerUp"]),
                    t_capture_ns=1_700_000_000_123_456_789)


def corrected() -> CorrectedFrame:
    return CorrectedFrame(source="face", seq=9, raw=W, corrected=W[::-1], distance_raw=[0.5, 0.25],
                          distance_corrected=[0.05, 0.025], mode=Mode.BLEND, alpha=0.5, mask=ALL_CHANNELS_MASK,
                          t_capture_ns=1, t_in_ns=2, t_out_ns=3)


def test_sizes_are_fixed() -> None:
    assert HEADER_BYTES == 64 and RAW_BYTES == 64 + 52 * 4
    assert CORRECTED_BYTES == 64 + 4 + 4 + 16 + 32 + 2 * 52 * 4 <= MAX_MESSAGE_BYTES
    assert len(raw().to_bytes()) == RAW_BYTES and len(corrected().to_bytes()) == CORRECTED_BYTES


def test_raw_round_trip() -> None:
    f = raw()
    g = RawFrame.from_bytes(f.to_bytes())
    assert (g.source, g.seq, g.mask, g.t_capture_ns, g.schema) == (f.source, f.seq, f.mask, f.t_capture_ns, 1)
    np.testing.assert_array_equal(g.weights, W)
    assert peek_kind(f.to_bytes()) == 1 and peek_kind(b"ONM") is None


def test_corrected_round_trip() -> None:
    f = corrected()
    g = CorrectedFrame.from_bytes(f.to_bytes())
    assert (g.source, g.seq, g.mode, g.alpha, g.t_in_ns, g.t_out_ns, g.n_regions) == ("face", 9, Mode.BLEND, 0.5,
                                                                                      2, 3, 2)
    np.testing.assert_array_equal(g.corrected, W[::-1])
    np.testing.assert_array_equal(g.distance_raw[:2], [0.5, 0.25])
    assert np.isnan(g.distance_raw[2:]).all()


POSE = Pose.from_euler((0.3, -0.2, 0.1), (0.05, 0.1, 0.0), (-0.05, 0.1, 0.0), head_position=(0.01, -0.02, 0.5))


def _same_pose(a: Pose | None, b: Pose) -> None:
    assert a is not None
    for name in ("head_rotation", "head_position", "left_eye", "right_eye"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-6)


def test_pose_block_round_trips_on_both_kinds() -> None:
    f = RawFrame(source="webcam", seq=1, weights=W, pose=POSE)
    data = f.to_bytes()
    assert len(data) == RAW_POSE_BYTES == RAW_BYTES + POSE_BYTES == RAW_BYTES + 60
    _same_pose(RawFrame.from_bytes(data).pose, POSE)
    c = CorrectedFrame(source="face", seq=2, raw=W, corrected=W, distance_raw=[0.1], distance_corrected=[0.0],
                       pose=POSE)
    data = c.to_bytes()
    assert len(data) == CORRECTED_POSE_BYTES == CORRECTED_BYTES + 60 <= MAX_MESSAGE_BYTES
    _same_pose(CorrectedFrame.from_bytes(data).pose, POSE)
    assert RawFrame.from_bytes(GOOD).pose is None and CorrectedFrame.from_bytes(corrected().to_bytes()).pose is None


def test_pose_block_layout_is_the_documented_floats() -> None:
    data = RawFrame(source="webcam", seq=1, weights=W, pose=POSE).to_bytes()
    floats = np.frombuffer(data[RAW_BYTES:], "<f4")
    np.testing.assert_allclose(floats, [*POSE.head_rotation, *POSE.head_position, *POSE.left_eye, *POSE.right_eye],
                               atol=1e-7)


def test_version_1_frames_still_decode() -> None:
    old = _patched(GOOD, 4, b"\x01")
    frame = RawFrame.from_bytes(old)
    assert frame.pose is None and frame.seq == 7
    np.testing.assert_array_equal(frame.weights, W)
    old_corrected = _patched(corrected().to_bytes(), 4, b"\x01")
    assert CorrectedFrame.from_bytes(old_corrected).mode == Mode.BLEND
    with_pose = RawFrame(source="webcam", seq=1, weights=W, pose=POSE).to_bytes()
    with pytest.raises(ProtocolError) as err:  # version 1 never had a pose block
        RawFrame.from_bytes(_patched(with_pose, 4, b"\x01"))
    assert err.value.reason == "bad_size"


SET = mask_of(["jawOpen"])


@pytest.mark.parametrize("pose", [None, POSE])
def test_set_mask_round_trips_on_both_kinds(pose: Pose | None) -> None:
    f = RawFrame(source="gamepad-1", seq=3, weights=W, mask=mask_of(["jawOpen", "browInnerUp"]), pose=pose,
                 set_mask=SET)
    data = f.to_bytes()
    assert data[4] == 3 and len(data) == (RAW_POSE_BYTES if pose else RAW_BYTES) + SET_BYTES
    assert int.from_bytes(data[-SET_BYTES:], "little") == SET  # the set mask ends the frame, after any pose block
    g = RawFrame.from_bytes(data)
    assert (g.set_mask, g.mask, g.seq) == (SET, f.mask, 3)
    if pose is not None:
        _same_pose(g.pose, POSE)
    c = CorrectedFrame(source="face", seq=2, raw=W, corrected=W, distance_raw=[0.1], distance_corrected=[0.0],
                       pose=pose, set_mask=0)  # 0: every channel estimated, which is not "unknown"
    data = c.to_bytes()
    assert data[4] == 3 and len(data) == (CORRECTED_POSE_BYTES if pose else CORRECTED_BYTES) + SET_BYTES
    assert CorrectedFrame.from_bytes(data).set_mask == 0


def test_a_frame_that_says_nothing_of_intent_is_the_version_2_bytes() -> None:
    """None (unknown) is written as version 2: what an older decoder reads, and what older encoders wrote."""
    assert GOOD[4] == 2 and len(GOOD) == RAW_BYTES and RawFrame.from_bytes(GOOD).set_mask is None
    old = _patched(GOOD, 4, b"\x01")
    assert RawFrame.from_bytes(old).set_mask is None
    assert CorrectedFrame.from_bytes(corrected().to_bytes()).set_mask is None
    assert set(RAW_SIZES) == {272, 332, 280, 340}


def test_bad_set_masks_are_refused() -> None:
    data = RawFrame(source="gamepad-1", seq=3, weights=W, set_mask=SET).to_bytes()
    with pytest.raises(ProtocolError) as err:
        RawFrame.from_bytes(data[:-SET_BYTES] + (1 << 55).to_bytes(8, "little"))
    assert err.value.reason == "bad_mask" and "set mask" in str(err.value)
    with pytest.raises(ProtocolError) as err:  # a version-2 frame has no set mask: 8 bytes more is the wrong size
        RawFrame.from_bytes(_patched(data, 4, b"\x02"))
    assert err.value.reason == "bad_size"
    with pytest.raises(ValueError):
        RawFrame("a", 0, W, set_mask=1 << 52)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_bad_pose_is_refused(bad: float) -> None:
    data = RawFrame(source="webcam", seq=1, weights=W, pose=POSE).to_bytes()
    with pytest.raises(ProtocolError) as err:
        RawFrame.from_bytes(_patched(data, RAW_BYTES + 4, np.float32(bad).tobytes()))
    assert err.value.reason == "bad_pose"
    zero_quaternion = _patched(data, RAW_BYTES, bytes(16))
    with pytest.raises(ProtocolError) as err:
        RawFrame.from_bytes(zero_quaternion)
    assert err.value.reason == "bad_pose"


def test_little_endian_layout() -> None:
    data = raw().to_bytes()
    assert data[:4] == b"ONMD" and data[4] == 2 and data[5] == 1  # version 2: no set mask
    assert int.from_bytes(data[6:8], "little") == 1  # schema
    assert data[8:17] == b"gamepad-1" and data[17:40] == bytes(23)
    assert int.from_bytes(data[40:48], "little") == 7
    assert int.from_bytes(data[48:56], "little") == 1_700_000_000_123_456_789
    assert int.from_bytes(data[56:64], "little") == mask_of(["jawOpen", "browInnerUp"])
    np.testing.assert_array_equal(np.frombuffer(data[64:], "<f4"), W)


def _patched(data: bytes, offset: int, value: bytes) -> bytes:
    return data[:offset] + value + data[offset + len(value):]


GOOD = raw().to_bytes()
NAN = _patched(GOOD, 64, np.float32(np.nan).tobytes())


@pytest.mark.parametrize(("data", "reason"), [
    (GOOD[:10], "short"),
    (GOOD + bytes(MAX_MESSAGE_BYTES), "oversized"),
    (b"XXXX" + GOOD[4:], "bad_magic"),
    (_patched(GOOD, 4, b"\x04"), "bad_version"),
    (_patched(GOOD, 4, b"\x03"), "bad_size"),  # version 3 ends with the set mask: 8 bytes more
    (_patched(GOOD, 5, b"\x02"), "bad_kind"),
    (GOOD[:-4], "bad_size"),
    (_patched(GOOD, 6, b"\x09\x00"), "bad_schema"),
    (_patched(GOOD, 56, (1 << 60).to_bytes(8, "little")), "bad_mask"),
    (_patched(GOOD, 8, bytes(32)), "bad_source"),
    (_patched(GOOD, 8, b"\xff\xfe"), "bad_source"),
    (_patched(GOOD, 8, b"a\x00b"), "bad_source"),
    (NAN, "non_finite"),
    (_patched(GOOD, 100, np.float32(np.inf).tobytes()), "non_finite"),
])
def test_every_raw_reason(data: bytes, reason: str) -> None:
    with pytest.raises(ProtocolError) as err:
        RawFrame.from_bytes(data)
    assert err.value.reason == reason


def test_corrected_reasons() -> None:
    good = corrected().to_bytes()
    with pytest.raises(ProtocolError) as err:
        CorrectedFrame.from_bytes(_patched(good, 64, b"\x09"))
    assert err.value.reason == "bad_mode"
    with pytest.raises(ProtocolError) as err:
        CorrectedFrame.from_bytes(_patched(good, CORRECTED_BYTES - 4, np.float32(np.nan).tobytes()))
    assert err.value.reason == "non_finite"
    with pytest.raises(ProtocolError) as err:
        CorrectedFrame.from_bytes(GOOD)
    assert err.value.reason == "bad_kind"


def test_encoding_refuses_bad_frames() -> None:
    for bad in (lambda: RawFrame("", 0, W), lambda: RawFrame("x" * 33, 0, W), lambda: RawFrame("a\x00", 0, W),
                lambda: RawFrame("a", 0, W[:3]), lambda: RawFrame("a", 0, W, mask=1 << 52),
                lambda: CorrectedFrame("a", 0, W, W, [0] * 5, [0])):
        with pytest.raises(ValueError):
            bad()


_SPLICE = st.binary(min_size=1, max_size=16)
GOOD_POSE = RawFrame(source="webcam", seq=1, weights=W, pose=POSE).to_bytes()
GOOD_SET = RawFrame(source="midi", seq=1, weights=W, pose=POSE, set_mask=SET).to_bytes()


@settings(max_examples=500, deadline=None)
@given(st.one_of(st.binary(max_size=2 * MAX_MESSAGE_BYTES),
                 st.builds(lambda i, b: _patched(GOOD, i % RAW_BYTES, b), st.integers(0, RAW_BYTES), _SPLICE),
                 st.builds(lambda i, b: _patched(corrected().to_bytes(), i % CORRECTED_BYTES, b),
                           st.integers(0, CORRECTED_BYTES), _SPLICE),
                 st.builds(lambda i, b: _patched(GOOD_POSE, i % RAW_POSE_BYTES, b), st.integers(0, RAW_POSE_BYTES),
                           _SPLICE),
                 st.builds(lambda i, b: _patched(GOOD_SET, i % len(GOOD_SET), b), st.integers(0, len(GOOD_SET)),
                           _SPLICE)))
def test_decoding_garbage_raises_only_protocol_errors(data: bytes) -> None:
    for decode in (RawFrame.from_bytes, CorrectedFrame.from_bytes):
        try:
            frame = decode(data)
        except ProtocolError as err:
            assert err.reason
        else:
            again = frame.to_bytes()  # whatever decodes re-encodes to a frame that decodes the same
            assert decode(again).to_bytes() == again


def _doc_table(text: str, heading: str) -> list[tuple[int, int, str]]:
    """(offset, size, field) rows of the table under ``heading`` in docs/protocol.md."""
    section = text.split(heading, 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) >= 3 and cells[0].isdigit():
            rows.append((int(cells[0]), int(cells[1]), cells[2]))
    return rows


def test_protocol_doc_matches_the_dtypes() -> None:
    from pathlib import Path

    from onmodel.wire import CORRECTED_DTYPE, CORRECTED_POSE_DTYPE, RAW_DTYPE, RAW_POSE_DTYPE, RAW_POSE_SET_DTYPE

    text = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    header = _doc_table(text, "### Header")
    pose_block = _doc_table(text, "### Pose block")
    for heading, dtype, pose_dtype in (("### Raw frame", RAW_DTYPE, RAW_POSE_DTYPE),
                                       ("### Corrected frame", CORRECTED_DTYPE, CORRECTED_POSE_DTYPE)):
        documented = header + _doc_table(text, heading)
        actual = [(dtype.fields[n][1], dtype.fields[n][0].itemsize, n) for n in dtype.names]
        assert documented == actual
        assert f"{dtype.itemsize} bytes" in heading + text.split(heading, 1)[1].split("\n", 1)[0]
        # the pose block's offsets are relative to the end of the frame it follows
        with_pose = [(dtype.itemsize + offset, size, name) for offset, size, name in pose_block]
        assert documented + with_pose == [(pose_dtype.fields[n][1], pose_dtype.fields[n][0].itemsize, n)
                                          for n in pose_dtype.names]
    assert f"{POSE_BYTES} bytes" in text.split("### Pose block", 1)[1].split("\n", 1)[0]
    # the set mask ends a version-3 frame, after the pose block when there is one
    set_block = _doc_table(text, "### Set mask")
    end = RAW_POSE_DTYPE.itemsize
    assert [(end + o, size, name) for o, size, name in set_block] == [
        (RAW_POSE_SET_DTYPE.fields[n][1], RAW_POSE_SET_DTYPE.fields[n][0].itemsize, n)
        for n in RAW_POSE_SET_DTYPE.names[len(RAW_POSE_DTYPE.names):]]
    assert f"{SET_BYTES} bytes" in text.split("### Set mask", 1)[1].split("\n", 1)[0]


def test_protocol_doc_lists_the_52_names_with_their_indices() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    section = text.split("### Channel indices", 1)[1].split("\n## ", 1)[0].split("\n### ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        # the table is laid out in column pairs: index | name | index | name ...
        rows += [(int(cells[i]), cells[i + 1]) for i in range(0, len(cells) - 1, 2) if cells[i].isdigit()]
    assert sorted(rows) == list(enumerate(ARKIT_NAMES))


@settings(max_examples=300, deadline=None)
@given(edits=st.lists(st.tuples(st.integers(0, RAW_POSE_BYTES - 1), st.integers(0, 255)), max_size=6),
       with_pose=st.booleans(), with_set=st.booleans())
def test_the_batch_checks_agree_with_the_decoder(edits: list[tuple[int, int]], with_pose: bool,
                                                 with_set: bool) -> None:
    """A frame passes raw_batch_checks (and decode_source) exactly when RawFrame.from_bytes decodes it, with and
    without a pose block, with and without the set mask."""
    data = bytearray(RawFrame("src", 7, np.full(52, 0.25, np.float32), pose=POSE if with_pose else None,
                              set_mask=SET if with_set else None).to_bytes())
    for at, value in edits:
        data[at % len(data)] = value
    frames, ok = raw_batch_checks(bytes(data) * 2, pose=with_pose, set_mask=with_set)
    try:
        RawFrame.from_bytes(bytes(data))
        decodes = True
    except ProtocolError:
        decodes = False
    try:
        batch_ok = bool(ok[0]) and bool(decode_source(bytes(frames["source"][0])))
    except ProtocolError:
        batch_ok = False
    assert batch_ok == decodes and ok[0] == ok[1]
