"""The projection as an ONNX graph, for engines that run ONNX in-process (Unity Sentis, Unreal NNE, onnxruntime).

Built with the onnx helper API straight from the bundle's numpy weights (no torch). The graph computes exactly what
:meth:`Manifold.project_with_distance` computes in "project" mode:

* input ``weights`` float32 (N, 52), ARKit order; NaN counts as 0 and everything is clipped to [0, 1];
* per region: Gather its channels, Gemm + ReLU per hidden layer, Gemm + Sigmoid, and the distance
  ``‖x_R − P_R(x)‖``;
* output ``corrected`` float32 (N, 52): the regions' outputs and the passed-through channels, gathered back into
  ARKit order; output ``distance`` float32 (N, n_regions), regions in manifest order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from onmodel import __version__
from onmodel.extras import require
from onmodel.projector.manifold import Manifold
from onmodel.schema import N_CHANNELS

#: Opset 17 (ONNX 1.12, 2022): old enough for every engine listed above, and it has all the operators used here.
OPSET = 17
_ACTIVATIONS = {"relu": "Relu", "sigmoid": "Sigmoid"}


def build_graph(manifold: Manifold) -> Any:  # an onnx.ModelProto (onnx is imported lazily: an optional extra)
    """The ONNX model of ``manifold``'s projection (see the module docstring)."""
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []

    def const(name: str, value: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(value, name))
        return name

    def node(op: str, inputs: list[str], output: str, **attrs: Any) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    zero = const("zero", np.array(0.0, np.float32))
    one = const("one", np.array(1.0, np.float32))
    x = node("Where", [node("IsNaN", ["weights"], "is_nan"), zero, "weights"], "finite")
    x = node("Clip", [x, zero, one], "x")
    parts, distances, order = [], [], []
    for region in manifold.regions:
        index = manifold.region_indices(region)
        order.append(index)
        h = x_r = node("Gather", [x, const(f"{region}.index", index.astype(np.int64))], f"{region}.x", axis=1)
        for i, (w, b, act) in enumerate(manifold.layers(region)):
            if act not in _ACTIVATIONS:
                raise ValueError(f"region {region!r} layer {i}: activation {act!r} has no ONNX export")
            h = node("Gemm", [h, const(f"{region}.{i}.weight", w), const(f"{region}.{i}.bias", b)],
                     f"{region}.{i}.linear")
            h = node(_ACTIVATIONS[act], [h], f"{region}.{i}.{act}")
        parts.append(h)
        diff = node("Sub", [x_r, h], f"{region}.diff")
        sq = node("Mul", [diff, diff], f"{region}.sq")
        axes = const(f"{region}.axes", np.array([1], np.int64))
        distances.append(node("Sqrt", [node("ReduceSum", [sq, axes], f"{region}.sum", keepdims=1)],
                              f"{region}.distance"))
    projected = np.concatenate(order)
    passthrough = np.setdiff1d(np.arange(N_CHANNELS), projected)
    if passthrough.size:
        parts.append(node("Gather", [x, const("passthrough.index", passthrough.astype(np.int64))], "passthrough",
                          axis=1))
        order.append(passthrough)
    stacked = node("Concat", parts, "stacked", axis=1)
    inverse = np.argsort(np.concatenate(order)).astype(np.int64)  # stacked column of each canonical channel
    node("Gather", [stacked, const("canonical.index", inverse)], "corrected", axis=1)
    node("Concat", distances, "distance", axis=1)

    graph = helper.make_graph(
        nodes, "onmodel_projection", [helper.make_tensor_value_info("weights", TensorProto.FLOAT, ["N", N_CHANNELS])],
        [helper.make_tensor_value_info("corrected", TensorProto.FLOAT, ["N", N_CHANNELS]),
         helper.make_tensor_value_info("distance", TensorProto.FLOAT, ["N", len(manifold.regions)])],
        initializer=inits)
    model = helper.make_model(graph, producer_name="onmodel", producer_version=__version__,
                              opset_imports=[helper.make_opsetid("", OPSET)],
                              doc_string="onmodel: projection of ARKit blendshape weights onto a learned manifold "
                                         "of natural faces")
    model.ir_version = 8  # what opset 17 shipped with; engines with older runtimes reject newer IR versions
    helper.set_model_props(model, {"onmodel.model_version": manifold.version,
                                   "onmodel.weights_sha256": str(manifold.manifest["weights_sha256"]),
                                   "onmodel.regions": ",".join(manifold.regions)})
    return model


def export_onnx(manifold: Manifold, path: str | Path) -> Path:
    """Check and write the ONNX model of ``manifold``'s projection to ``path``."""
    require("onnx", "ONNX export")
    import onnx

    model = build_graph(manifold)
    onnx.checker.check_model(model, full_check=True)
    path = Path(path)
    try:
        onnx.save_model(model, str(path))
    except OSError as err:
        from onmodel.errors import ConfigError

        raise ConfigError(f"cannot write {path}: {err.strerror}") from err
    return path
