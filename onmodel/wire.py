"""The bus wire protocol: fixed-size little-endian binary frames, decodable from any language (docs/protocol.md).

Two message kinds share one 64-byte header:

* ``RawFrame`` (kind 1): what a driver publishes: the source, a sequence number, the capture time, and float32[52]
  weights in canonical ARKit order with a mask of the channels the source drives.
* ``CorrectedFrame`` (kind 2): what the daemon publishes: the raw and corrected weights, the distance to the manifold
  per region before and after correction, the mode, and receive/send timestamps so clients can measure latency.

Either kind may end with an optional **pose block** (head rotation and position, each eye's rotation: see
:mod:`onmodel.pose`); a frame without one is the same bytes as before. Version 2 added the block; version-1 frames
(never with a pose) still decode. A version-3 frame ends with the **set mask**: the channels a person sets directly (a
slider, a fader, a gamepad axis, a pin), which the manifold holds, as opposed to channels a model estimated (a webcam,
a captured take), which it denoises. A frame that says nothing about intent (``set_mask`` None) is written as
version 2, the same bytes as before; version-1 and -2 frames decode with ``set_mask`` None (unknown).

Times are nanoseconds since the Unix epoch (``time.time_ns()``), so latency can be measured across processes and,
with synchronised clocks, across hosts. Decoding validates everything and raises ``ProtocolError`` with a short
``reason`` tag that the daemon counts in its stats.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TypeVar

import numpy as np

from onmodel.errors import ProtocolError
from onmodel.pose import Pose
from onmodel.schema import ALL_CHANNELS_MASK, N_CHANNELS, SCHEMA_ARKIT52

MAGIC = b"ONMD"
VERSION = 3
#: What a frame without a set mask is written as: version 2 (a decoder of version 2 still reads it).
VERSION_WITHOUT_SET_MASK = 2
#: Versions a decoder accepts: 1 (no pose block), 2 (optional pose block) and 3 (then the set mask).
ACCEPTED_VERSIONS = (1, 2, 3)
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


# The layout, one table: (field, struct code, count). Both the numpy dtypes (for clients decoding batches with
# np.frombuffer, and for the protocol doc's test) and the struct codecs (the fast path) are built from it.
_HEADER_FIELDS = [
    ("magic", "4s", 1),
    ("version", "B", 1),
    ("kind", "B", 1),
    ("schema", "H", 1),
    ("source", f"{SOURCE_ID_BYTES}s", 1),
    ("seq", "Q", 1),
    ("t_capture_ns", "Q", 1),
    ("mask", "Q", 1),
]
_RAW_FIELDS = _HEADER_FIELDS + [("weights", "f", N_CHANNELS)]
_CORRECTED_FIELDS = _HEADER_FIELDS + [
    ("mode", "B", 1),
    ("n_regions", "B", 1),
    ("_reserved", "H", 1),
    ("alpha", "f", 1),
    ("t_in_ns", "Q", 1),
    ("t_out_ns", "Q", 1),
    ("distance_raw", "f", MAX_REGIONS),
    ("distance_corrected", "f", MAX_REGIONS),
    ("raw", "f", N_CHANNELS),
    ("corrected", "f", N_CHANNELS),
]
#: The optional pose block after either kind's fields: quaternions (x, y, z, w), position in metres.
_POSE_FIELDS = [
    ("head_rotation", "f", 4),
    ("head_position", "f", 3),
    ("left_eye", "f", 4),
    ("right_eye", "f", 4),
]
#: The set mask that ends a version-3 frame, after the pose block if there is one.
_SET_FIELDS = [("set_mask", "Q", 1)]
_NUMPY_CODES = {"B": "<u1", "H": "<u2", "Q": "<u8", "f": "<f4"}


def _dtype(fields: list[tuple[str, str, int]]) -> np.dtype:
    def numpy_code(code: str) -> str:
        return f"S{code[:-1]}" if code.endswith("s") else _NUMPY_CODES[code]
    return np.dtype([(name, numpy_code(code), (count,)) if count > 1 else (name, numpy_code(code))
                     for name, code, count in fields])


def _struct(fields: list[tuple[str, str, int]]) -> struct.Struct:
    return struct.Struct("<" + "".join(f"{count}{code}" if count > 1 else code for _, code, count in fields))


RAW_DTYPE = _dtype(_RAW_FIELDS)
CORRECTED_DTYPE = _dtype(_CORRECTED_FIELDS)
RAW_POSE_DTYPE = _dtype(_RAW_FIELDS + _POSE_FIELDS)
CORRECTED_POSE_DTYPE = _dtype(_CORRECTED_FIELDS + _POSE_FIELDS)
RAW_SET_DTYPE = _dtype(_RAW_FIELDS + _SET_FIELDS)
RAW_POSE_SET_DTYPE = _dtype(_RAW_FIELDS + _POSE_FIELDS + _SET_FIELDS)
HEADER_BYTES = _dtype(_HEADER_FIELDS).itemsize
RAW_BYTES = RAW_DTYPE.itemsize
CORRECTED_BYTES = CORRECTED_DTYPE.itemsize
POSE_BYTES = _dtype(_POSE_FIELDS).itemsize
RAW_POSE_BYTES = RAW_BYTES + POSE_BYTES
CORRECTED_POSE_BYTES = CORRECTED_BYTES + POSE_BYTES
SET_BYTES = 8
#: Every size a raw frame may have -> (it has a pose block, it ends with the set mask).
RAW_LAYOUTS = {RAW_BYTES: (False, False), RAW_POSE_BYTES: (True, False), RAW_BYTES + SET_BYTES: (False, True),
               RAW_POSE_BYTES + SET_BYTES: (True, True)}
RAW_SIZES = tuple(RAW_LAYOUTS)
_POSE = _struct(_POSE_FIELDS)
_SET = _struct(_SET_FIELDS)
_HEADER = _struct(_HEADER_FIELDS)
# The scalar fields of a corrected frame after the header; its float arrays follow, read with np.frombuffer.
_CORRECTED_SCALARS = _struct(_CORRECTED_FIELDS[len(_HEADER_FIELDS):len(_HEADER_FIELDS) + 6])
_DISTANCES_AT = HEADER_BYTES + _CORRECTED_SCALARS.size
assert _struct(_RAW_FIELDS).size == RAW_BYTES and _struct(_CORRECTED_FIELDS).size == CORRECTED_BYTES
assert _POSE.size == POSE_BYTES and _SET.size == SET_BYTES


def encode_pose(pose: Pose | None) -> bytes:
    """The pose block of ``pose`` (empty for None: the frame then ends where a version-1 frame ends)."""
    if pose is None:
        return b""
    return _POSE.pack(*pose.head_rotation, *pose.head_position, *pose.left_eye, *pose.right_eye)


def _decode_pose(data: bytes, offset: int, end: int) -> Pose | None:
    """The pose block at ``offset`` when the frame's fields end at ``end`` after it, else None."""
    if end == offset:
        return None
    v = _POSE.unpack_from(data, offset)
    try:
        return Pose(v[0:4], v[4:7], v[7:11], v[11:15])
    except ValueError as err:  # NaN, Inf or a zero quaternion
        raise ProtocolError(f"pose block: {err}", reason="bad_pose") from None


def encode_set_mask(set_mask: int | None) -> bytes:
    """The set mask that ends a version-3 frame (empty for None: the frame is then a version-2 frame)."""
    return b"" if set_mask is None else _SET.pack(set_mask)


def _check_set_mask(set_mask: int | None) -> None:
    if set_mask is not None and not 0 <= set_mask <= ALL_CHANNELS_MASK:
        raise ValueError(f"set_mask must fit in {N_CHANNELS} bits, got {set_mask:#x}")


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


_T = TypeVar("_T")


def _trusted(cls: type[_T], **fields: object) -> _T:
    """An instance from already-validated decoded fields, skipping ``__post_init__`` (the decode hot path): each
    field set through its slot's own descriptor, a third cheaper than ``object.__setattr__`` by name."""
    obj = object.__new__(cls)
    slots = cls.__dict__
    for name, value in fields.items():
        slots[name].__set__(obj, value)
    return obj


#: MAX_REGIONS NaN distance slots as little-endian float32: a corrected frame fills its unused slots from these.
_NAN_SLOTS = np.full(MAX_REGIONS, np.nan, "<f4").tobytes()


def encode_corrected(source: str, seq: int, raw: np.ndarray, corrected: np.ndarray, distance_raw: np.ndarray,
                     distance_corrected: np.ndarray, mode: Mode, alpha: float, mask: int, t_capture_ns: int,
                     t_in_ns: int, t_out_ns: int, n_regions: int | None = None, pose: Pose | None = None,
                     set_mask: int | None = None) -> bytes:
    """The bytes of a corrected frame from fields the caller vouches for, without building a ``CorrectedFrame``.

    The daemon's hot path. ``raw``/``corrected`` are float32 (52,); the distances have at most MAX_REGIONS slots
    and are NaN-padded here; ``n_regions`` defaults to the number of slots given; ``pose`` adds the pose block,
    ``set_mask`` the set mask (a version-3 frame).
    """
    n = distance_raw.shape[0]
    pad = _NAN_SLOTS[4 * n:]  # the unused slots as bytes: no padded array to allocate and fill per frame
    return b"".join((
        _pack_header(Kind.CORRECTED, source, seq, t_capture_ns, mask, SCHEMA_ARKIT52, set_mask),
        _CORRECTED_SCALARS.pack(int(mode), n if n_regions is None else n_regions, 0, alpha, t_in_ns, t_out_ns),
        distance_raw.astype("<f4", copy=False).tobytes(), pad,
        distance_corrected.astype("<f4", copy=False).tobytes(), pad,
        raw.astype("<f4", copy=False).tobytes(), corrected.astype("<f4", copy=False).tobytes(),
        encode_pose(pose), encode_set_mask(set_mask),
    ))


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One frame from a driver. ``weights`` is float32[52] in ARKit order; only channels set in ``mask`` count.

    ``pose``: the head and eye pose, for a source that tracks one (None: the frame carries no pose block).
    ``set_mask``: bit *i* set where a person sets channel *i* directly (it holds), clear where a model estimated it
    (it is denoised); None where the source does not say (the manifold then guesses from how sparse the face is).
    """

    source: str
    seq: int
    weights: np.ndarray
    mask: int = ALL_CHANNELS_MASK
    t_capture_ns: int = field(default_factory=time.time_ns)
    schema: int = SCHEMA_ARKIT52
    pose: Pose | None = None
    set_mask: int | None = None

    def __post_init__(self) -> None:
        _encode_source(self.source)
        object.__setattr__(self, "weights", _weights(self.weights, "weights"))
        if not 0 <= self.mask <= ALL_CHANNELS_MASK:
            raise ValueError(f"mask must fit in {N_CHANNELS} bits, got {self.mask:#x}")
        _check_set_mask(self.set_mask)

    def to_bytes(self) -> bytes:
        return _pack_header(Kind.RAW, self.source, self.seq, self.t_capture_ns, self.mask, self.schema,
                            self.set_mask) \
            + self.weights.astype("<f4", copy=False).tobytes() + encode_pose(self.pose) + encode_set_mask(self.set_mask)

    @classmethod
    def from_bytes(cls, data: bytes) -> RawFrame:
        source, seq, t_capture_ns, mask, end, set_mask = _check(data, Kind.RAW, RAW_BYTES)
        weights = _native_f32(np.frombuffer(data, "<f4", N_CHANNELS, HEADER_BYTES))
        _check_finite(weights, "weights")
        return _trusted(cls, source=source, seq=seq, weights=weights, mask=mask, t_capture_ns=t_capture_ns,
                        schema=SCHEMA_ARKIT52, pose=_decode_pose(data, RAW_BYTES, end), set_mask=set_mask)


@dataclass(frozen=True, slots=True)
class CorrectedFrame:
    """One frame from the daemon: raw and corrected weights, distances per region (NaN-padded to MAX_REGIONS),
    the merged source's pose when one has a pose (passed through, smoothed but never projected), and the channels
    the correction held as set (``set_mask``; None when no source said which channels a person sets)."""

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
    pose: Pose | None = None
    set_mask: int | None = None

    def __post_init__(self) -> None:
        _encode_source(self.source)
        _check_set_mask(self.set_mask)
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
        return encode_corrected(self.source, self.seq, self.raw, self.corrected, self.distance_raw,
                                self.distance_corrected, self.mode, self.alpha, self.mask, self.t_capture_ns,
                                self.t_in_ns, self.t_out_ns, self.n_regions, self.pose, self.set_mask)

    @classmethod
    def from_bytes(cls, data: bytes) -> CorrectedFrame:
        source, seq, t_capture_ns, mask, end, set_mask = _check(data, Kind.CORRECTED, CORRECTED_BYTES)
        mode, _, _, alpha, t_in_ns, t_out_ns = _CORRECTED_SCALARS.unpack_from(data, HEADER_BYTES)
        try:
            mode = Mode(mode)
        except ValueError:
            raise ProtocolError(f"unknown mode {mode}", reason="bad_mode") from None
        floats = _native_f32(np.frombuffer(data, "<f4", 2 * MAX_REGIONS + 2 * N_CHANNELS, _DISTANCES_AT))
        raw, corrected = floats[2 * MAX_REGIONS:-N_CHANNELS], floats[-N_CHANNELS:]
        _check_finite(raw, "raw")
        _check_finite(corrected, "corrected")
        return _trusted(cls, source=source, seq=seq, raw=raw, corrected=corrected,
                        distance_raw=floats[:MAX_REGIONS], distance_corrected=floats[MAX_REGIONS:2 * MAX_REGIONS],
                        mode=mode, alpha=alpha, mask=mask, t_capture_ns=t_capture_ns, t_in_ns=t_in_ns,
                        t_out_ns=t_out_ns, schema=SCHEMA_ARKIT52, pose=_decode_pose(data, CORRECTED_BYTES, end),
                        set_mask=set_mask)


def _pack_header(kind: Kind, source: str, seq: int, t_capture_ns: int, mask: int, schema: int,
                 set_mask: int | None) -> bytes:
    version = VERSION_WITHOUT_SET_MASK if set_mask is None else VERSION
    return _HEADER.pack(MAGIC, version, int(kind), schema, _encode_source(source), seq, t_capture_ns, mask)


def _sizes(version: int, size: int) -> tuple[int, ...]:
    """The sizes a frame of ``version`` may have, ``size`` being its kind's fields alone."""
    if version == 1:
        return (size,)
    with_pose = (size, size + POSE_BYTES)
    return with_pose if version == 2 else tuple(s + SET_BYTES for s in with_pose)


def _check(data: bytes, kind: Kind, size: int) -> tuple[str, int, int, int, int, int | None]:
    """Validate the header and size of ``data`` (``size`` is its kind's fields alone: a pose block may follow from
    version 2 on, and the set mask ends a version-3 frame); return its (source, seq, t_capture_ns, mask, where the
    pose block would end, set mask or None)."""
    if len(data) < HEADER_BYTES:
        raise ProtocolError(f"message of {len(data)} bytes is shorter than the {HEADER_BYTES}-byte header",
                            reason="short")
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}", reason="oversized")
    magic, version, got_kind, schema, source, seq, t_capture_ns, mask = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}", reason="bad_magic")
    if version not in ACCEPTED_VERSIONS:
        raise ProtocolError(f"unsupported protocol version {version} (this build reads "
                            f"{', '.join(map(str, ACCEPTED_VERSIONS))})", reason="bad_version")
    if got_kind != kind:
        raise ProtocolError(f"expected message kind {int(kind)} ({kind.name}), got {got_kind}", reason="bad_kind")
    sizes = _sizes(version, size)
    if len(data) not in sizes:
        told = f"{sizes[0]}" if len(sizes) == 1 else f"{sizes[0]} or {sizes[1]} (with a pose block)"
        raise ProtocolError(f"{kind.name} version-{version} message must be {told} bytes, got {len(data)}",
                            reason="bad_size")
    if schema != SCHEMA_ARKIT52:
        raise ProtocolError(f"unknown schema id {schema}", reason="bad_schema")
    if mask > ALL_CHANNELS_MASK:
        raise ProtocolError(f"mask {mask:#x} sets bits beyond channel {N_CHANNELS - 1}", reason="bad_mask")
    if version < 3:
        return decode_source(source), seq, t_capture_ns, mask, len(data), None
    end = len(data) - SET_BYTES
    (set_mask,) = _SET.unpack_from(data, end)
    if set_mask > ALL_CHANNELS_MASK:
        raise ProtocolError(f"set mask {set_mask:#x} sets bits beyond channel {N_CHANNELS - 1}", reason="bad_mask")
    return decode_source(source), seq, t_capture_ns, mask, end, set_mask


_RAW_BATCH_DTYPES = {(False, False): RAW_DTYPE, (True, False): RAW_POSE_DTYPE, (False, True): RAW_SET_DTYPE,
                     (True, True): RAW_POSE_SET_DTYPE}


def raw_batch_checks(data: bytes, pose: bool = False, set_mask: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The checks :meth:`RawFrame.from_bytes` makes, at once for ``data``: n raw frames of one size back to back
    (RAW_BYTES; with ``pose`` each has its pose block, with ``set_mask`` each ends with the set mask).

    Returns (the frames as a structured array of that layout, (n,) bool: passed every check but the source id's,
    which :func:`decode_source` makes one frame at a time). A receiver draining a flood validates every frame this
    way for a fraction of a microsecond each, and decodes fully only the frames it uses.
    """
    frames = np.frombuffer(data, _RAW_BATCH_DTYPES[pose, set_mask])
    if set_mask:
        version = (frames["version"] == 3) & (frames["set_mask"] <= ALL_CHANNELS_MASK)
    else:
        version = (frames["version"] == 2) | ((frames["version"] == 1) & (not pose))
    ok = ((frames["magic"] == MAGIC) & version & (frames["kind"] == Kind.RAW)
          & (frames["schema"] == SCHEMA_ARKIT52) & (frames["mask"] <= ALL_CHANNELS_MASK)
          & np.isfinite(frames["weights"]).all(axis=1))
    if pose:  # as Pose does: finite numbers, and quaternions that are rotations (not near zero)
        for name in ("head_rotation", "left_eye", "right_eye"):
            q = frames[name].astype(np.float64)
            ok &= np.isfinite(q).all(axis=1) & (np.sqrt((q * q).sum(axis=1)) >= 1e-6)
        ok &= np.isfinite(frames["head_position"]).all(axis=1)
    return frames, ok


def decode_source(padded: bytes) -> str:
    """The source id in a header's NUL-padded field; ProtocolError (``bad_source``) if it is not a valid one."""
    try:
        source = padded.rstrip(b"\x00").decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError("source id is not UTF-8", reason="bad_source") from None
    if not source:
        raise ProtocolError("empty source id", reason="bad_source")
    if "\x00" in source:  # only trailing NULs are padding: one inside the id is padding gone wrong
        raise ProtocolError("source id holds a NUL byte before its end", reason="bad_source")
    return source


_LITTLE_ENDIAN = sys.byteorder == "little"


def _native_f32(wire_floats: np.ndarray) -> np.ndarray:
    """A native float32 copy of little-endian floats read off the wire: a plain copy on a little-endian host, a
    sixth of ``astype``'s cost on the caches a 60 Hz daemon finds cold between frames."""
    return wire_floats.copy() if _LITTLE_ENDIAN else wire_floats.astype(np.float32)


def _check_finite(values: np.ndarray, name: str) -> None:
    # min and max propagate NaN and reach +-Inf, so both are finite exactly when every value is: cheaper than
    # np.isfinite(values).all() on cold caches, and a receiver's range check right after runs the same reductions warm
    if not (math.isfinite(values.min()) and math.isfinite(values.max())):
        raise ProtocolError(f"{name} holds NaN or Inf", reason="non_finite")


def peek_kind(data: bytes) -> int | None:
    """The kind byte of a message, or None when it is too short to hold a header."""
    return data[5] if len(data) >= HEADER_BYTES else None
