"""Rig evaluation: the vectorised form equals the explicit per-shape sum; normals; the ARKit name map; bundle checks."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from onmodel.errors import BundleError
from onmodel.schema import ARKIT_NAMES, INDEX
from onmodel.viewer.name_map import build_name_map, rule_targets
from onmodel.viewer.rig import DEFAULT_RIG, Rig, VertexNormals, identity_preset


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig.load()


def test_evaluation_equals_the_explicit_sum(rig: Rig) -> None:
    rng = np.random.default_rng(0)
    w = rng.uniform(0, 1, rig.n_shapes).astype(np.float32)
    explicit = rig.neutral.astype(np.float64).copy()
    for k in range(rig.n_shapes):  # f = b0 + Σ w_k (b_k − b0), one shape at a time
        explicit += w[k] * rig.shape_delta(k)
    assert np.abs(rig.evaluate_shapes(w) - explicit).max() < 1e-4


def test_arkit_frame_goes_through_the_name_map(rig: Rig) -> None:
    arkit = np.zeros(52, np.float32)
    arkit[INDEX["browInnerUp"]] = 0.5
    arkit[INDEX["mouthSmileLeft"]] = 1.0
    arkit[INDEX["tongueOut"]] = 1.0  # unmapped: moves nothing
    got = rig.evaluate(arkit)
    s = rig.shape_names.index
    want = (rig.neutral + 0.5 * rig.shape_delta(s("browInnerUp_L")) + 0.5 * rig.shape_delta(s("browInnerUp_R"))
            + rig.shape_delta(s("mouthSmile_L")))
    assert np.abs(got - want).max() < 1e-5
    assert np.array_equal(rig.evaluate(np.zeros(52)), rig.neutral)


def test_out_buffer_and_identity_base(rig: Rig) -> None:
    c = identity_preset(3, len(rig.identity_names))
    assert c is not None and np.abs(c).max() <= 2.5
    base = rig.identity_base(c)
    explicit = rig.neutral + sum(c[i] * (rig.identity_base(np.eye(4)[i]) - rig.neutral) for i in range(4))
    assert np.abs(base - explicit).max() < 1e-4
    w = np.zeros(52, np.float32)
    w[INDEX["jawOpen"]] = 1.0
    out = base.copy()
    got = rig.evaluate(w, base=base, out=out)
    assert got is out
    assert np.abs(got - (base + rig.shape_delta(rig.shape_names.index("jawOpen")))).max() < 1e-5
    assert identity_preset(0, 4) is None
    with pytest.raises(ValueError, match="4 identity shapes"):
        rig.identity_base(np.ones(3))


def test_wrong_weight_shapes(rig: Rig) -> None:
    with pytest.raises(ValueError, match="52 channels"):
        rig.evaluate(np.zeros(51))
    with pytest.raises(ValueError, match="53 shape weights"):
        rig.evaluate_shapes(np.zeros(52))


def test_normals_match_an_explicit_loop() -> None:
    rng = np.random.default_rng(1)
    vertices = rng.normal(size=(30, 3)).astype(np.float32)
    triangles = rng.integers(0, 29, size=(40, 3))
    triangles = triangles[(triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                          & (triangles[:, 0] != triangles[:, 2])]
    want = np.zeros((30, 3))
    for a, b, c in triangles:
        n = np.cross(vertices[b] - vertices[a], vertices[c] - vertices[a])
        for v in (a, b, c):
            want[v] += n
    length = np.linalg.norm(want, axis=1, keepdims=True)
    want = np.divide(want, length, out=np.zeros_like(want), where=length > 0)
    assert np.abs(VertexNormals(triangles, 30)(vertices) - want).max() < 1e-5


def test_normals_of_the_head_point_outwards(rig: Rig) -> None:
    normals = VertexNormals(rig.part_triangles("face"), rig.n_vertices)(rig.neutral)
    nose_tip = rig.landmarks[30]  # Multi-PIE landmark 30: the tip of the nose, facing the camera (+z)
    assert normals[nose_tip, 2] > 0.8


# -- the name map --------------------------------------------------------------------------------------------------

def test_name_rule() -> None:
    ict = ["browInnerUp_L", "browInnerUp_R", "eyeBlink_L", "eyeBlink_R", "jawLeft", "mouthLeft", "cheekPuff_L",
           "cheekPuff_R"]
    assert rule_targets("eyeBlinkLeft", ict) == ["eyeBlink_L"]
    assert rule_targets("browInnerUp", ict) == ["browInnerUp_L", "browInnerUp_R"]
    assert rule_targets("cheekPuff", ict) == ["cheekPuff_L", "cheekPuff_R"]
    assert rule_targets("jawLeft", ict) == ["jawLeft"]  # a shape of its own, not the left half of "jaw"
    assert rule_targets("mouthLeft", ict) == ["mouthLeft"]
    assert rule_targets("tongueOut", ict) == []
    # A rig named like ARKit itself maps one to one.
    channels, shapes = build_name_map(list(ARKIT_NAMES))
    assert channels.tolist() == shapes.tolist() == list(range(52))


def test_default_rig_name_map(rig: Rig) -> None:
    assert rig.unmapped() == ["tongueOut"]
    m = rig.arkit_to_shapes
    assert m.shape == (53, 52)
    s = rig.shape_names.index
    assert m[s("browInnerUp_L"), INDEX["browInnerUp"]] == m[s("browInnerUp_R"), INDEX["browInnerUp"]] == 1
    assert m[s("eyeBlink_L"), INDEX["eyeBlinkLeft"]] == 1 and m[s("eyeBlink_L")].sum() == 1
    assert (m.sum(axis=1) == 1).all()  # every ICT shape is driven by exactly one channel


# -- bundle validation -----------------------------------------------------------------------------------------------

def _arrays() -> dict[str, np.ndarray]:
    with np.load(DEFAULT_RIG, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def test_bad_bundles(tmp_path: Path) -> None:
    with pytest.raises(BundleError, match="no such rig bundle"):
        Rig.load(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(BundleError, match="not a readable rig bundle"):
        Rig.load(junk)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(DEFAULT_RIG.read_bytes()[:100_000])
    with pytest.raises(BundleError):
        Rig.load(truncated)
    arrays = _arrays()
    del arrays["shape_deltas"]
    with pytest.raises(BundleError, match="missing shape_deltas"):
        Rig(arrays)
    arrays = _arrays()
    arrays["shape_vertices"] = arrays["shape_vertices"].copy()
    arrays["shape_vertices"][0] = 10**6
    with pytest.raises(BundleError, match="outside the mesh"):
        Rig(arrays)
    arrays = _arrays()
    arrays["map_shapes"] = arrays["map_shapes"] + 100
    with pytest.raises(BundleError, match="map_channels"):
        Rig(arrays)
    arrays = _arrays()
    arrays["version"] = np.array(99)
    with pytest.raises(BundleError, match="unsupported rig bundle"):
        Rig(arrays)


def test_pickled_arrays_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "pickled.npz"
    arrays = _arrays()
    arrays["source"] = np.array([{"evil": 1}], dtype=object)
    np.savez(path, **arrays)
    assert zipfile.is_zipfile(path)
    with pytest.raises(BundleError, match="not a readable rig bundle"):
        Rig.load(path)


@pytest.mark.parametrize(("key", "value", "message"), [
    ("triangles", np.zeros((0, 3), np.int32), "triangles must be"),
    ("version", np.array("1"), "version must be a single integer"),
    ("max_error_cm", np.array("small"), "max_error_cm must be a single number"),
    ("part_names", np.array("face"), "part_names must be a 1-d array of text"),
    ("shape_names", np.array("jaw"), "shape_names must be a 1-d array of text"),
    ("neutral", np.array([["a", "b", "c"]]), "neutral must be a 2-d array of numbers"),
])
def test_rig_info_on_a_malformed_rig_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       key: str, value: np.ndarray, message: str) -> None:
    """Each of these used to end ``onmodel rig info`` in a traceback (min of an empty array, int('1'), len of 0-d)."""
    from onmodel.cli import main

    arrays = _arrays()
    arrays[key] = value
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    assert main(["rig", "info", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {message}" in err and "Traceback" not in err
