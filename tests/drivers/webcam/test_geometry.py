"""MediaPipe's canonical face from the bundle's geometry metadata: shape, frame, the rigid landmarks, bad bytes."""

from __future__ import annotations

import struct
import zipfile

import numpy as np
import pytest

from onmodel.drivers.webcam.geometry import N_CANONICAL, parse_geometry
from onmodel.drivers.webcam.models import DEFAULT_TASK, GEOMETRY_MEMBER, load_face_models
from onmodel.errors import BundleError


@pytest.fixture(scope="module")
def face():
    return load_face_models().geometry


def test_canonical_face_is_in_the_pose_frame_and_metres(face):
    v = face.vertices
    assert v.shape == (N_CANONICAL, 3)
    assert 0.12 < np.ptp(v[:, 1]) < 0.25  # a face, in metres
    assert v[263, 0] > 0 > v[33, 0]  # the subject's left eye's outer corner at +x
    assert v[10, 1] > v[1, 1] > v[152, 1]  # forehead above nose tip above chin: +y up
    assert v[1, 2] > v[234, 2]  # the nose tip is in front of the cheek's edge: +z out of the face
    np.testing.assert_allclose(v[263], v[33] * [-1, 1, 1], atol=1e-6)  # symmetric about x = 0


def test_rigid_landmarks_are_mediapipes_33_weighted_and_leave_out_the_jaw(face):
    assert len(face.rigid_ids) == len(face.rigid_weights) == 33
    assert np.all(face.rigid_weights > 0)
    assert 152 not in face.rigid_ids and 17 not in face.rigid_ids  # chin, lower lip


def _field(number: int, wire: int, payload: bytes) -> bytes:
    key = bytes([number << 3 | wire])
    if wire == 2:
        return key + bytes([len(payload)]) + payload
    return key + payload


def test_malformed_metadata_says_what_is_wrong():
    with pytest.raises(ValueError, match="no canonical_mesh"):
        parse_geometry(b"")
    short_mesh = _field(1, 2, _field(3, 5, struct.pack("<f", 1.0)))
    with pytest.raises(ValueError, match="vertex_buffer"):
        parse_geometry(short_mesh)
    with pytest.raises(ValueError, match="runs past the end"):
        parse_geometry(b"\x0a\x7f\x00")


def test_bundle_without_geometry_is_a_bundle_error_naming_the_member(tmp_path):
    stripped = tmp_path / "stripped.task"
    with zipfile.ZipFile(DEFAULT_TASK) as src, zipfile.ZipFile(stripped, "w") as dst:
        for name in src.namelist():
            if name != GEOMETRY_MEMBER:
                dst.writestr(name, src.read(name))
    with pytest.raises(BundleError, match=GEOMETRY_MEMBER):
        load_face_models(stripped)
    broken = tmp_path / "broken.task"
    with zipfile.ZipFile(DEFAULT_TASK) as src, zipfile.ZipFile(broken, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, b"\x0a\x7f" if name == GEOMETRY_MEMBER else src.read(name))
    with pytest.raises(BundleError, match=rf"broken.task \[{GEOMETRY_MEMBER}\]"):
        load_face_models(broken)
