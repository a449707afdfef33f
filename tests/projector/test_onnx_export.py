"""The ONNX export of the projection, run in onnxruntime against the numpy path."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.projector.bundle import RegionSpec
from onmodel.projector.manifold import Manifold
from onmodel.projector.onnx_export import OPSET, OPTIONAL_INPUTS, build_graph, export_onnx
from onmodel.schema import DEFAULT_REGIONS, INDEX
from tests.projector.projector_helpers import write_bundle

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _faces(n: int, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).uniform(-0.2, 1.2, size=(n, 52)).astype(np.float32)
    x[0, :3] = [np.nan, np.inf, -np.inf]
    return x


@pytest.mark.parametrize("which", ["random", "mixed"])
def test_onnx_matches_numpy(tmp_path, bundle_dir, which):
    if which == "mixed":
        specs = [RegionSpec("top", DEFAULT_REGIONS["top"], (9, 3, 9, 5), encoder_layers=2),
                 RegionSpec("bottom", DEFAULT_REGIONS["bottom"], (6,))]
        bundle_dir = write_bundle(tmp_path / "mixed", specs, seed=4)
    model = Manifold.load(bundle_dir)
    path = export_onnx(model, tmp_path / "p.onnx")
    session = _session(path)
    for n in (1, 7, 256):
        x = _faces(n, seed=n)
        corrected, distance = session.run(["corrected", "distance"], {"weights": x})
        expected, d_expected, _ = model.project_with_distance(x)
        assert corrected.dtype == np.float32 and corrected.shape == (n, 52) and distance.shape == (n, 2)
        assert np.abs(corrected - expected).max() < 1e-5
        assert np.abs(distance - d_expected).max() < 1e-5


def _trusted(model: Manifold, gate: str, passes: int, partial: bool) -> Manifold:
    """``model`` under a trust region calibrated on random faces, so every branch of the operator is taken."""
    d = model.distance(_faces(400, seed=9)[1:])
    band = dict(zip(model.regions, np.percentile(d, 30, axis=0).tolist(), strict=True))
    far = dict(zip(model.regions, np.percentile(d, 70, axis=0).tolist(), strict=True))
    section = {"operator": "trust_region", "gate": gate, "natural_band": band, "far": far, "far_passes": passes}
    if partial:
        section["partial"] = {"sparse": [2, 4], "active": [0.02, 0.08]}
        section["full"] = 1.5
    return model.with_projection(section)


@pytest.mark.parametrize(("gate", "passes", "partial"), [("soft", 1, False), ("ramp", 2, True), ("soft", 3, True)])
def test_onnx_computes_the_trust_region(tmp_path, bundle_dir, gate, passes, partial):
    model = _trusted(Manifold.load(bundle_dir), gate, passes, partial)
    session = _session(export_onnx(model, tmp_path / "t.onnx"))
    x = _faces(300, seed=3)
    x[100:200] *= np.random.default_rng(1).uniform(0, 1, (100, 52)) < 0.06  # partial faces: a few channels driven
    corrected, distance = session.run(["corrected", "distance"], {"weights": x})
    expected, d_expected, _ = model.project_with_distance(x)
    assert not np.allclose(expected, Manifold.load(bundle_dir).project(x), atol=1e-3)  # the trust region acts
    assert np.abs(corrected - expected).max() < 1e-5
    assert np.abs(distance - d_expected).max() < 1e-5


@pytest.mark.parametrize("trusted", [False, True])
def test_onnx_takes_pins_set_channels_and_blend(tmp_path, bundle_dir, trusted):
    """Every optional input against Manifold.project_with_distance with the same arguments."""
    model = Manifold.load(bundle_dir)
    if trusted:
        model = _trusted(model, "ramp", 2, partial=True)
    session = _session(export_onnx(model, tmp_path / "s.onnx"))
    n = 120
    x = _faces(n, seed=5)
    x[40:80] *= np.random.default_rng(2).uniform(0, 1, (40, 52)) < 0.06  # partial faces
    rng = np.random.default_rng(8)
    per_face = rng.uniform(0, 1, (n, 52)) < 0.1
    one_mask = np.zeros(52, bool)
    one_mask[[INDEX["jawOpen"], INDEX["eyeBlinkLeft"], INDEX["eyeBlinkRight"]]] = True
    pins = {"mouthSmileLeft": 0.7, "browInnerUp": 0.2, "eyeLookUpLeft": 0.9}
    pin_mask = np.zeros((1, 52), np.float32)
    pin_values = np.zeros((1, 52), np.float32)
    for name, value in pins.items():
        pin_mask[0, INDEX[name]], pin_values[0, INDEX[name]] = 1.0, value
    cases = [  # (onnx feeds, Manifold keyword arguments)
        ({}, {}),
        ({"set_channels": per_face.astype(np.float32), "set_known": np.ones((n, 1), np.float32)},
         {"set_channels": per_face}),
        ({"set_channels": one_mask[None].astype(np.float32), "set_known": np.ones((1, 1), np.float32)},
         {"set_channels": one_mask}),
        ({"pin_mask": pin_mask, "pin_values": pin_values}, {"pins": pins}),
        ({"pin_mask": pin_mask, "pin_values": pin_values, "set_channels": per_face.astype(np.float32),
          "set_known": np.ones((n, 1), np.float32)}, {"pins": pins, "set_channels": per_face}),
        ({"alpha": np.array([0.3], np.float32), "pin_mask": pin_mask, "pin_values": pin_values},
         {"mode": "blend", "alpha": 0.3, "pins": pins}),
        ({"alpha": np.array([0.0], np.float32)}, {"mode": "off"}),
    ]
    for feeds, kwargs in cases:
        corrected, distance = session.run(["corrected", "distance"], {"weights": x, **feeds})
        expected, d_expected, _ = model.project_with_distance(x, **kwargs)
        assert np.abs(corrected - expected).max() < 1e-5, kwargs
        assert np.abs(distance - d_expected).max() < 1e-5, kwargs
        for name, value in kwargs.get("pins", {}).items():
            assert np.all(corrected[:, INDEX[name]] == np.float32(value))
        if "set_channels" in kwargs:  # set channels hold exactly (where no pin overrides them)
            held = np.broadcast_to(kwargs["set_channels"], x.shape) & (pin_mask == 0 if "pins" in kwargs else True)
            assert np.all(corrected[held] == np.clip(np.nan_to_num(x, nan=0.0), 0, 1)[held])


def test_graph_interface_and_metadata(bundle_dir):
    model = Manifold.load(bundle_dir)
    proto = build_graph(model)
    onnx.checker.check_model(proto, full_check=True)
    graph = proto.graph
    assert [i.name for i in graph.input] == ["weights", *OPTIONAL_INPUTS]
    assert {i.name for i in graph.initializer} >= set(OPTIONAL_INPUTS)  # their defaults
    assert [o.name for o in graph.output] == ["corrected", "distance"]
    dims = [d.dim_param or d.dim_value for d in graph.input[0].type.tensor_type.shape.dim]
    assert dims == ["N", 52]
    assert proto.opset_import[0].version == OPSET
    props = {p.key: p.value for p in proto.metadata_props}
    assert props["onmodel.model_version"] == model.version and props["onmodel.regions"] == "top,bottom"
    assert {n.op_type for n in graph.node} <= {"IsNaN", "Where", "Clip", "Gather", "Gemm", "Relu", "Sigmoid", "Sub",
                                              "Mul", "Add", "Max", "Min", "Div", "ReduceSum", "Sqrt", "Concat",
                                              "Greater", "GreaterOrEqual", "Cast"}


def test_unwritable_path_is_a_clear_error(tmp_path, bundle_dir):
    from onmodel.errors import ConfigError

    with pytest.raises(ConfigError, match="cannot write"):
        export_onnx(Manifold.load(bundle_dir), tmp_path / "missing" / "p.onnx")
