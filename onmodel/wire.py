"""The bus wire protocol: fixed-size little-endian binary frames, decodable from any language (docs/protocol.md).

Two message kinds share one 64-byte header:

* ``RawFrame`` (kind 1): what a driver publishes: the source, a sequence number, the capture time, and float32[52]
  weights in canonical ARKit order with a mask of the channels the source drives.
* ``CorrectedFrame`` (kind 2): what the daemon publishes: the raw and corrected weights, the distance to the manifold
  per region before and after correction, the mode, and receive/send timestamps so clients can measure latency.

Times are nanoseconds since the Unix epoch (``time.time_ns()``), so latency can be measured across processes and,
with synchronised clocks, across hosts. Decoding validates everything and raises ``ProtocolError`` with a short
``reason`` tag that the daemon counts in its stats.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from onmodel.errors import ProtocolError
from onmodel.schema import ALL_CHANNELS_MASK, N_CHANNELS, SCHEMA_ARKIT52

MAGIC = b"ONMD"
VERSION = 1
SOURCE_ID_BYTES = 32
#: Distance slots in a corrected frame; unused slots are NaN. Slot order is the model's region order.
MAX_REGIONS = 4
#: No valid message is larger than this; the daemon sets it as the socket's maximum message size.
MAX_MESSAGE_BYTES = 1024


class Kind(IntEnum):
    RAW = 1
    CORRECTED = 2


class Mode(IntEnum):
    """Projection mode of a corrected frame (see the projector's modes)."""

    OFF = 0
    PROJECT = 1
    BLEND = 2
    PINNED = 3


_HEADER = [
    ("magic", "S4"),
    ("version", "<u1"),
    ("kind", "<u1"),
    ("schema", "<u2"),
    ("source", f"S{SOURCE_ID_BYTES}"),
    ("seq", "<u8"),
    ("t_capture_ns", "<u8"),
    ("mask", "<u8"),
]
RAW_DTYPE = np.dtype(_HEADER + [("weights", "<f4", (N_CHANNELS,))])
CORRECTED_DTYPE = np.dtype(_HEADER + [
    ("mode", "<u1"),
    ("n_regions", "<u1"),
    ("_reserved", "<u2"),
    ("alpha", "<f4"),
    ("t_in_ns", "<u8"),
    ("t_out_ns", "<u8"),
    ("distance_raw", "<f4", (MAX_REGIONS,)),
    ("distance_corrected", "<f4", (MAX_REGIONS,)),
    ("raw", "<f4", (N_CHANNELS,)),
    ("corrected", "<f4", (N_CHANNELS,)),
])
HEADER_BYTES = np.dtype(_HEADER).itemsize
RAW_BYTES = RAW_DTYPE.itemsize
CORRECTED_BYTES = CORRECTED_DTYPE.itemsize


def _encode_source(source: str) -> bytes:
    data = source.encode("utf-8")
    if not data or len(data) > SOURCE_ID_BYTES or b"\x00" in data:
        raise ValueError(f"source id must be 1..{SOURCE_ID_BYTES} UTF-8 bytes without NUL, got {source!r}")
    return data


def _weights(values: np.ndarray | list[float], name: str) -> np.ndarray:
    arr = np.array(values, dtype=np.float32)  # a copy: a frame never shares memory with its caller
    if arr.shape != (N_CHANNELS,):
        raise ValueError(f"{name} must have shape ({N_CHANNELS},), got {arr.shape}")
    return arr


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One frame from a driver. ``weights`` is float32[52] in ARKit order; only channels set in ``mask`` count."""

    source: str
    seq: int
    weights: np.ndarray
    mask: int = ALL_CHANNELS_MASK
    t_capture_ns: int = field(default_factory=time.time_ns)
    schema: int = SCHEMA_ARKIT52

    def __post_init__(self) -> None:
        _encode_source(self.source)
        object.__setattr__(self, "weights", _weights(self.weights, "weights"))
        if not 0 <= self.mask <= ALL_CHANNELS_MASK:
            raise ValueError(f"mask must fit in {N_CHANNELS} bits, got {self.mask:#x}")

    def to_bytes(self) -> bytes:
        rec = np.zeros((), RAW_DTYPE)
        _fill_header(rec, Kind.RAW, self.source, self.seq, self.t_capture_ns, self.mask, self.schema)
        rec["weights"] = self.weights
        return rec.tobytes()

    @classmethod
    def from_bytes(cls, data: bytes) -> "RawFrame":
        rec = _check(data, Kind.RAW, RAW_DTYPE)
        weights = rec["weights"].astype(np.float32)
        _check_finite(weights, "weights")
        return cls(source=_decode_source(rec), seq=int(rec["seq"]), weights=weights, mask=int(rec["mask"]),
                   t_capture_ns=int(rec["t_capture_ns"]), schema=int(rec["schema"]))


@dataclass(frozen=True, slots=True)
class CorrectedFrame:
    """One frame from the daemon: raw and corrected weights, distances per region (NaN-padded to MAX_REGIONS)."""

    source: str
    seq: int
    raw: np.ndarray
    corrected: np.ndarray
    distance_raw: np.ndarray
    distance_corrected: np.ndarray
    mode: Mode = Mode.PROJECT
    alpha: float = 1.0
    mask: int = ALL_CHANNELS_MASK
    t_capture_ns: int = 0
    t_in_ns: int = 0
    t_out_ns: int = 0
    schema: int = SCHEMA_ARKIT52

    def __post_init__(self) -> None:
        _encode_source(self.source)
        object.__setattr__(self, "raw", _weights(self.raw, "raw"))
        object.__setattr__(self, "corrected", _weights(self.corrected, "corrected"))
        for name in ("distance_raw", "distance_corrected"):
            d = np.full(MAX_REGIONS, np.nan, np.float32)
            given = np.asarray(getattr(self, name), np.float32).ravel()
            if given.size > MAX_REGIONS:
                raise ValueError(f"{name}: at most {MAX_REGIONS} regions, got {given.size}")
            d[: given.size] = given
            object.__setattr__(self, name, d)
        object.__setattr__(self, "mode", Mode(self.mode))

    @property
    def n_regions(self) -> int:
        return int(np.count_nonzero(~np.isnan(self.distance_raw)))

    def to_bytes(self) -> bytes:
        rec = np.zeros((), CORRECTED_DTYPE)
        _fill_header(rec, Kind.CORRECTED, self.source, self.seq, self.t_capture_ns, self.mask, self.schema)
        rec["mode"] = int(self.mode)
        rec["n_regions"] = self.n_regions
        rec["alpha"] = self.alpha
        rec["t_in_ns"] = self.t_in_ns
        rec["t_out_ns"] = self.t_out_ns
        rec["distance_raw"] = self.distance_raw
        rec["distance_corrected"] = self.distance_corrected
        rec["raw"] = self.raw
        rec["corrected"] = self.corrected
        return rec.tobytes()

    @classmethod
    def from_bytes(cls, data: bytes) -> "CorrectedFrame":
        rec = _check(data, Kind.CORRECTED, CORRECTED_DTYPE)
        try:
            mode = Mode(int(rec["mode"]))
        except ValueError:
            raise ProtocolError(f"unknown mode {int(rec['mode'])}", reason="bad_mode") from None
        raw, corrected = rec["raw"].astype(np.float32), rec["corrected"].astype(np.float32)
        _check_finite(raw, "raw")
        _check_finite(corrected, "corrected")
        return cls(source=_decode_source(rec), seq=int(rec["seq"]), raw=raw, corrected=corrected,
                   distance_raw=rec["distance_raw"].copy(), distance_corrected=rec["distance_corrected"].copy(),
                   mode=mode, alpha=float(rec["alpha"]), mask=int(rec["mask"]),
                   t_capture_ns=int(rec["t_capture_ns"]), t_in_ns=int(rec["t_in_ns"]),
                   t_out_ns=int(rec["t_out_ns"]), schema=int(rec["schema"]))


def _fill_header(rec: np.ndarray, kind: Kind, source: str, seq: int, t_capture_ns: int, mask: int,
                 schema: int) -> None:
    rec["magic"] = MAGIC
    rec["version"] = VERSION
    rec["kind"] = int(kind)
    rec["schema"] = schema
    rec["source"] = _encode_source(source)
    rec["seq"] = seq
    rec["t_capture_ns"] = t_capture_ns
    rec["mask"] = mask


def _check(data: bytes, kind: Kind, dtype: np.dtype) -> np.ndarray:
    """Validate the header and size of ``data`` and view it as one record of ``dtype``."""
    if len(data) < HEADER_BYTES:
        raise ProtocolError(f"message of {len(data)} bytes is shorter than the {HEADER_BYTES}-byte header",
                            reason="short")
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}", reason="oversized")
    if data[:4] != MAGIC:
        raise ProtocolError(f"bad magic {bytes(data[:4])!r}, expected {MAGIC!r}", reason="bad_magic")
    version, got_kind = data[4], data[5]
    if version != VERSION:
        raise ProtocolError(f"unsupported protocol version {version} (this build speaks {VERSION})",
                            reason="bad_version")
    if got_kind != kind:
        raise ProtocolError(f"expected message kind {int(kind)} ({kind.name}), got {got_kind}", reason="bad_kind")
    if len(data) != dtype.itemsize:
        raise ProtocolError(f"{kind.name} message must be {dtype.itemsize} bytes, got {len(data)}",
                            reason="bad_size")
    rec = np.frombuffer(data, dtype=dtype, count=1)[0]
    if int(rec["schema"]) != SCHEMA_ARKIT52:
        raise ProtocolError(f"unknown schema id {int(rec['schema'])}", reason="bad_schema")
    if int(rec["mask"]) > ALL_CHANNELS_MASK:
        raise ProtocolError(f"mask {int(rec['mask']):#x} sets bits beyond channel {N_CHANNELS - 1}",
                            reason="bad_mask")
    return rec


def _decode_source(rec: np.ndarray) -> str:
    try:
        source = bytes(rec["source"]).decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError("source id is not UTF-8", reason="bad_source") from None
    if not source:
        raise ProtocolError("empty source id", reason="bad_source")
    if "\x00" in source:  # numpy strips trailing NULs only: one inside the id is padding gone wrong
        raise ProtocolError("source id holds a NUL byte before its end", reason="bad_source")
    return source


def _check_finite(values: np.ndarray, name: str) -> None:
    if not np.isfinite(values).all():
        raise ProtocolError(f"{name} holds NaN or Inf", reason="non_finite")


def peek_kind(data: bytes) -> int | None:
    """The kind byte of a message, or None when it is too short to hold a header."""
    return data[5] if len(data) >= HEADER_BYTES else None
