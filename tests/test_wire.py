"""The wire protocol: round trips, every ProtocolError reason, and decoding garbage never raises anything else."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onmodel.errors import ProtocolError
from onmodel.schema import ALL_CHANNELS_MASK, mask_of
from onmodel.wire import (
    CORRECTED_BYTES,
    HEADER_BYTES,
    MAX_MESSAGE_BYTES,
    RAW_BYTES,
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


def test_little_endian_layout() -> None:
    data = raw().to_bytes()
    assert data[:4] == b"ONMD" and data[4] == 1 and data[5] == 1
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
    (_patched(GOOD, 4, b"\x02"), "bad_version"),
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


@settings(max_examples=500, deadline=None)
@given(st.one_of(st.binary(max_size=2 * MAX_MESSAGE_BYTES),
                 st.builds(lambda i, b: _patched(GOOD, i % RAW_BYTES, b), st.integers(0, RAW_BYTES), _SPLICE),
                 st.builds(lambda i, b: _patched(corrected().to_bytes(), i % CORRECTED_BYTES, b),
                           st.integers(0, CORRECTED_BYTES), _SPLICE)))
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

    from onmodel.wire import CORRECTED_DTYPE, RAW_DTYPE

    text = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    header = _doc_table(text, "### Header")
    for heading, dtype in (("### Raw frame", RAW_DTYPE), ("### Corrected frame", CORRECTED_DTYPE)):
        documented = header + _doc_table(text, heading)
        actual = [(dtype.fields[n][1], dtype.fields[n][0].itemsize, n) for n in dtype.names]
        assert documented == actual
        assert f"{dtype.itemsize} bytes" in heading + text.split(heading, 1)[1].split("\n", 1)[0]


@settings(max_examples=300, deadline=None)
@given(edits=st.lists(st.tuples(st.integers(0, RAW_BYTES - 1), st.integers(0, 255)), max_size=6))
def test_the_batch_checks_agree_with_the_decoder(edits: list[tuple[int, int]]) -> None:
    """A frame passes raw_batch_checks (and decode_source) exactly when RawFrame.from_bytes decodes it."""
    data = bytearray(RawFrame("src", 7, np.full(52, 0.25, np.float32)).to_bytes())
    for at, value in edits:
        data[at] = value
    frames, ok = raw_batch_checks(bytes(data) * 2)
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
