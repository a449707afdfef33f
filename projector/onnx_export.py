"""The projection as an ONNX graph, for engines that run ONNX in-process (Unity Sentis, Unreal NNE, onnxruntime).

Built with the onnx helper API straight from the bundle's numpy weights (no torch). The graph computes exactly what
:meth:`Manifold.project_with_distance` computes in "project" mode:

* input ``weights`` float32 (N, 52), ARKit order; NaN counts as 0 and everything is clipped to [0, 1];
* per region: Gather its channels, Gemm + ReLU per hidden layer, Gemm + Sigmoid (``P_R``), and the distance
  ``‖x_R − P_R(x)‖``; with a trust region (the manifest's ``projection``), also ``P_R`` applied ``far_passes`` times,
  blended in for faces beyond ``far``, and the gate that scales the move (soft or ramp, as the run time);
* output ``corrected`` float32 (N, 52): the regions' outputs and the passed-through channels, gathered back into
  ARKit order; output ``distance`` float32 (N, n_regions), regions in manifest order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from onmodel import __version__
from onmodel.extras import require
from onmodel.projector.manifold import FAR_BLEND, Manifold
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
    tiny = const("tiny", np.array(1e-12, np.float32))

    def gate_node(kind: str, d: str, band: str, full: float, name: str) -> str:
        """The gate of manifold._gate: soft ``max(0, 1 − band/d)`` or ramp ``clip((d/band − 1)/(full − 1), 0, 1)``."""
        if kind == "soft":
            ratio = node("Div", [band, node("Max", [d, tiny], f"{name}.d_safe")], f"{name}.ratio")
            return node("Max", [node("Sub", [one, ratio], f"{name}.one_minus"), zero], name)
        excess = node("Sub", [node("Div", [d, band], f"{name}.ratio"), one], f"{name}.excess")
        width = const(f"{name}.width", np.array(full - 1.0, np.float32))
        return node("Clip", [node("Div", [excess, width], f"{name}.share"), zero, one], name)
    x = node("Where", [node("IsNaN", ["weights"], "is_nan"), zero, "weights"], "finite")
    x = node("Clip", [x, zero, one], "x")
    parts, distances, order = [], [], []
    trust = manifold.trust
    for j, region in enumerate(manifold.regions):
        index = manifold.region_indices(region)
        order.append(index)
        layers = manifold.layers(region)
        for i, (w, b, act) in enumerate(layers):
            if act not in _ACTIVATIONS:
                raise ValueError(f"region {region!r} layer {i}: activation {act!r} has no ONNX export")
            const(f"{region}.{i}.weight", w)
            const(f"{region}.{i}.bias", b)

        def chain(h: str, tag: str, region: str = region, acts: tuple[str, ...] = tuple(a for *_, a in layers)
                  ) -> str:
            for i, act in enumerate(acts):
                h = node("Gemm", [h, f"{region}.{i}.weight", f"{region}.{i}.bias"], f"{region}.{tag}{i}.linear")
                h = node(_ACTIVATIONS[act], [h], f"{region}.{tag}{i}.{act}")
            return h

        def norm(move: str, tag: str, region: str = region) -> str:
            sq = node("Mul", [move, move], f"{region}.{tag}.sq")
            axes = const(f"{region}.{tag}.axes", np.array([1], np.int64))
            return node("Sqrt", [node("ReduceSum", [sq, axes], f"{region}.{tag}.sum", keepdims=1)],
                        f"{region}.{tag}.norm")

        x_r = node("Gather", [x, const(f"{region}.index", index.astype(np.int64))], f"{region}.x", axis=1)
        p = chain(x_r, "")
        move = node("Sub", [p, x_r], f"{region}.move")
        distance = norm(move, "distance")
        if trust is None:
            parts.append(p)
        else:
            if trust.far_passes > 1:
                target = p
                for k in range(1, trust.far_passes):
                    target = chain(target, f"pass{k}.")
                far = const(f"{region}.far", np.array(trust.far[j], np.float32))
                blend = const(f"{region}.far_blend", np.array(FAR_BLEND * trust.far[j], np.float32))
                share = node("Clip", [node("Div", [node("Sub", [distance, far], f"{region}.beyond"), blend],
                                           f"{region}.far_ratio"), zero, one], f"{region}.far_share")
                extra = node("Mul", [share, node("Sub", [target, p], f"{region}.far_step")], f"{region}.far_move")
                move = node("Add", [move, extra], f"{region}.target_move")
                d = norm(move, "target")
            else:
                d = distance
            band = const(f"{region}.band", np.array(trust.band[j], np.float32))
            gate = gate_node(trust.gate, d, band, trust.full, f"{region}.gate")
            if trust.sparse is not None:
                lo, hi = trust.active
                few, many = trust.sparse
                share = node("Clip", [node("Div", [node("Sub", [x_r, const(f"{region}.active_lo", np.array(
                    lo, np.float32))], f"{region}.above"), const(f"{region}.active_span", np.array(
                        hi - lo, np.float32))], f"{region}.active_ratio"), zero, one], f"{region}.active")
                count = node("ReduceSum", [share, const(f"{region}.count_axes", np.array([1], np.int64))],
                             f"{region}.count", keepdims=1)
                partial = node("Clip", [node("Div", [node("Sub", [const(f"{region}.many", np.array(
                    many, np.float32)), count], f"{region}.below_many"), const(f"{region}.sparse_span", np.array(
                        many - few, np.float32))], f"{region}.partial_ratio"), zero, one], f"{region}.partial")
                partial_band = const(f"{region}.partial_band", np.array(trust.partial_band * trust.band[j], np.float32))
                partial_gate = gate_node(trust.sparse_gate, d, partial_band, trust.full, f"{region}.partial_gate")
                gate = node("Add", [node("Mul", [node("Sub", [one, partial], f"{region}.whole"), gate],
                                         f"{region}.whole_gate"),
                                    node("Mul", [partial, partial_gate], f"{region}.partial_part")],
                            f"{region}.blended_gate")
            corrected = node("Add", [x_r, node("Mul", [gate, move], f"{region}.scaled")], f"{region}.gated")
            if trust.sparse is not None:
                corrected = node("Max", [corrected, node("Mul", [partial, x_r], f"{region}.floor")],
                                 f"{region}.kept")
            parts.append(corrected)
        distances.append(distance)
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
