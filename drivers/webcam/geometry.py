"""MediaPipe's canonical face geometry, read from the face landmarker bundle's ``geometry_pipeline_metadata``.

The bundle (Apache-2.0, as its models) carries the metadata of MediaPipe's face geometry pipeline as a binary
protobuf: the canonical face mesh (468 vertices, centimetres, in the frame of :mod:`onmodel.pose`: +x the subject's
left, +y up, +z out of the face) and the landmarks MediaPipe's own Procrustes fit trusts as rigid (33 of them, with
weights: forehead, nose, eye corners, cheekbones; no jaw or lips). The message is three fields deep and fixed, so a
protobuf wire reader of a few lines reads it; the protobuf runtime and MediaPipe's .proto files are not needed.

Message layout (mediapipe/modules/face_geometry/protos): GeometryPipelineMetadata {1: Mesh3d canonical_mesh,
2: repeated WeightedLandmarkRef procrustes_landmark_basis, 3: InputSource}; Mesh3d {1: vertex_type, 2: primitive_type,
3: repeated float vertex_buffer (x, y, z, u, v per vertex), 4: repeated uint32 index_buffer}; WeightedLandmarkRef
{1: uint32 landmark_id, 2: float weight}.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

N_CANONICAL = 468
_FLOATS_PER_VERTEX = 5  # VERTEX_PT: position x, y, z and texture u, v
_VARINT, _FIXED64, _BYTES, _FIXED32 = 0, 1, 2, 5


@dataclass(frozen=True)
class CanonicalFace:
    """The canonical mesh ``vertices`` (468, 3) in metres, and the rigid landmarks' ids (n,) and weights (n,)."""

    vertices: np.ndarray
    rigid_ids: np.ndarray
    rigid_weights: np.ndarray


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(data):
            raise ValueError("truncated varint")
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def _fields(data: bytes) -> Iterator[tuple[int, int, int | bytes]]:
    """(field number, wire type, value) of each field of a protobuf message: ints for varints, bytes otherwise."""
    i = 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        value: int | bytes
        if wire == _VARINT:
            value, i = _varint(data, i)
        elif wire in (_FIXED32, _FIXED64):
            size = 4 if wire == _FIXED32 else 8
            value, i = data[i:i + size], i + size
        elif wire == _BYTES:
            size, i = _varint(data, i)
            value, i = data[i:i + size], i + size
        else:
            raise ValueError(f"unsupported wire type {wire} in field {number}")
        if i > len(data):
            raise ValueError(f"field {number} runs past the end of the message")
        yield number, wire, value


def _floats(values: list[int | bytes], field: str) -> np.ndarray:
    """A repeated float, written either packed (one bytes value) or one fixed32 per element."""
    raw = b"".join(v for v in values if isinstance(v, bytes))
    if len(raw) % 4:
        raise ValueError(f"{field}: {len(raw)} bytes is not a whole number of floats")
    return np.frombuffer(raw, "<f4").astype(np.float64)


def parse_geometry(data: bytes) -> CanonicalFace:
    """The canonical face from the metadata's bytes; ValueError saying what is wrong."""
    mesh, basis = None, []
    for number, _, value in _fields(data):
        if number == 1 and isinstance(value, bytes):
            mesh = value
        elif number == 2 and isinstance(value, bytes):
            ref = {n: v for n, _, v in _fields(value)}
            landmark, weight = ref.get(1, 0), ref.get(2, b"\0\0\0\0")
            if not isinstance(landmark, int) or not isinstance(weight, bytes) or len(weight) != 4:
                raise ValueError("procrustes_landmark_basis: malformed landmark reference")
            basis.append((landmark, struct.unpack("<f", weight)[0]))
    if mesh is None:
        raise ValueError("no canonical_mesh")
    vertex_buffer = _floats([v for n, _, v in _fields(mesh) if n == 3], "canonical_mesh.vertex_buffer")
    if vertex_buffer.size != N_CANONICAL * _FLOATS_PER_VERTEX:
        raise ValueError(f"canonical_mesh.vertex_buffer: {vertex_buffer.size} floats, expected "
                         f"{N_CANONICAL} vertices × {_FLOATS_PER_VERTEX}")
    if not basis:
        raise ValueError("no procrustes_landmark_basis")
    ids = np.array([b[0] for b in basis])
    if ids.max() >= N_CANONICAL:
        raise ValueError(f"procrustes_landmark_basis: landmark {ids.max()} is not on the canonical mesh")
    vertices = vertex_buffer.reshape(N_CANONICAL, _FLOATS_PER_VERTEX)[:, :3] / 100.0  # centimetres → metres
    return CanonicalFace(vertices, ids, np.array([b[1] for b in basis]))
