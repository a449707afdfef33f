"""The projection as an ONNX graph, for engines that run ONNX in-process (Unity Sentis, Unreal NNE, onnxruntime).

Built with the onnx helper API straight from the bundle's numpy weights (no torch). The graph computes what
:meth:`Manifold.project_with_distance` computes, pins, set channels and blend included:

* input ``weights`` float32 (N, 52), ARKit order; NaN counts as 0 and everything is clipped to [0, 1];
* inputs with defaults (each an initializer of the same name, so a caller may leave it out): ``set_channels``
  float32 (S, 52), 1 where a person set the channel, 0 where a model estimated it, and ``set_known`` float32 (S, 1),
  1 where ``set_channels`` says which channels are set, 0 where nobody says and a partial face's active channels are
  taken as set (defaults: zeros (1, 52) and 0: unknown); ``pin_mask`` float32 (Q, 52), 1 on pinned channels, with
  ``pin_values`` float32 (Q, 52) (defaults: zeros (1, 52): no pins); ``alpha`` float32 (1,): 1 projects, 0 is
  ``off``, in between ``blend`` (default 1). S and Q are 1 (every face) or N (per face);
* per region: Gather its channels, Gemm + ReLU per hidden layer, Gemm + Sigmoid (``P_R``), and the distance
  ``‖x_R − P_R(x)‖``; with a trust region (the manifest's ``projection``), the estimated face's correction (``P_R``
  applied ``far_passes`` times for faces beyond ``far``, the gate on the distance) and the completion around the
  held (set or pinned) channels: ``complete_passes`` rounds of ``P_R`` with the held values written back, blended in
  per region by how much it holds;
* the distance of the input as it came (before pins), with one more pass of ``P_R``;
* output ``corrected`` float32 (N, 52): the regions' outputs and the passed-through channels, gathered back into
  ARKit order; output ``distance`` float32 (N, n_regions) of the input, regions in manifest order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from onmodel import __version__
from onmodel.extras import require
from onmodel.projector.manifold import COMPLETE_PASSES, FAR_BLEND, Manifold
from onmodel.schema import N_CHANNELS

#: Opset 17 (ONNX 1.12, 2022): old enough for every engine listed above, and it has all the operators used here.
OPSET = 17
_ACTIVATIONS = {"relu": "Relu", "sigmoid": "Sigmoid"}
#: The optional inputs, their default values and shapes' first dimension (broadcast over the N faces).
OPTIONAL_INPUTS: dict[str, tuple[np.ndarray, str]] = {
    "set_channels": (np.zeros((1, N_CHANNELS), np.float32), "S"),
    "set_known": (np.zeros((1, 1), np.float32), "S"),
    "pin_mask": (np.zeros((1, N_CHANNELS), np.float32), "Q"),
    "pin_values": (np.zeros((1, N_CHANNELS), np.float32), "Q"),
    "alpha": (np.ones(1, np.float32), ""),
}


class _Graph:
    """Nodes and initializers being built, with small helpers that name every node by its output."""

    def __init__(self) -> None:
        from onnx import helper, numpy_helper

        self._helper, self._numpy_helper = helper, numpy_helper
        self.nodes: list[Any] = []
        self.inits: list[Any] = []
        self.zero = self.const("zero", np.array(0.0, np.float32))
        self.one = self.const("one", np.array(1.0, np.float32))
        self.tiny = self.const("tiny", np.array(1e-12, np.float32))
        self.axis1 = self.const("axis1", np.array([1], np.int64))

    def const(self, name: str, value: np.ndarray) -> str:
        self.inits.append(self._numpy_helper.from_array(value, name))
        return name

    def node(self, op: str, inputs: list[str], output: str, **attrs: Any) -> str:
        self.nodes.append(self._helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    def scalar(self, name: str, value: float) -> str:
        return self.const(name, np.array(value, np.float32))

    def clip01(self, x: str, name: str) -> str:
        return self.node("Clip", [x, self.zero, self.one], name)

    def row_sum(self, x: str, name: str) -> str:
        return self.node("ReduceSum", [x, self.axis1], name, keepdims=1)

    def norm(self, move: str, name: str) -> str:
        return self.node("Sqrt", [self.row_sum(self.node("Mul", [move, move], f"{name}.sq"), f"{name}.sum")], name)

    def lerp(self, a: str, b: str, t: str, name: str) -> str:
        """``a + t·(b − a)``, as the run time writes it."""
        return self.node("Add", [a, self.node("Mul", [t, self.node("Sub", [b, a], f"{name}.span")], f"{name}.step")],
                         name)

    def gate(self, kind: str, d: str, band: str, full: float, name: str) -> str:
        """The gate of manifold._gate: soft ``max(0, 1 − band/d)`` or ramp ``clip((d/band − 1)/(full − 1), 0, 1)``."""
        if kind == "soft":
            ratio = self.node("Div", [band, self.node("Max", [d, self.tiny], f"{name}.d_safe")], f"{name}.ratio")
            return self.node("Max", [self.node("Sub", [self.one, ratio], f"{name}.one_minus"), self.zero], name)
        excess = self.node("Sub", [self.node("Div", [d, band], f"{name}.ratio"), self.one], f"{name}.excess")
        return self.clip01(self.node("Div", [excess, self.scalar(f"{name}.width", full - 1.0)], f"{name}.share"), name)


def build_graph(manifold: Manifold) -> Any:  # an onnx.ModelProto (onnx is imported lazily: an optional extra)
    """The ONNX model of ``manifold``'s projection (see the module docstring)."""
    from onnx import TensorProto, helper

    g = _Graph()
    for name, (value, _) in OPTIONAL_INPUTS.items():
        g.const(name, value)
    x = g.node("Where", [g.node("IsNaN", ["weights"], "is_nan"), g.zero, "weights"], "finite")
    clipped = x = g.clip01(x, "clipped")
    pinned = g.node("GreaterOrEqual", ["pin_mask", g.scalar("half", 0.5)], "pinned")
    x = g.node("Where", [pinned, "pin_values", x], "x")  # pins written in
    pin = g.node("Cast", [pinned], "pin", to=TensorProto.FLOAT)
    parts: list[str] = []
    distances: list[str] = []
    order: list[np.ndarray] = []
    for j, region in enumerate(manifold.regions):
        index = manifold.region_indices(region)
        order.append(index)
        parts.append(_region(g, manifold, j, region, index, clipped, x, pin, distances))
    projected = np.concatenate(order)
    passthrough = np.setdiff1d(np.arange(N_CHANNELS), projected)
    if passthrough.size:
        parts.append(g.node("Gather", [x, g.const("passthrough.index", passthrough.astype(np.int64))], "passthrough",
                            axis=1))
        order.append(passthrough)
    stacked = g.node("Concat", parts, "stacked", axis=1)
    inverse = np.argsort(np.concatenate(order)).astype(np.int64)  # stacked column of each canonical channel
    full = g.node("Gather", [stacked, g.const("canonical.index", inverse)], "projected", axis=1)
    # Blend: (1 − alpha)·x + alpha·projected (alpha 1 is the projection, 0 is off), the pins written back.
    blended = g.node("Add", [g.node("Mul", [g.node("Sub", [g.one, "alpha"], "keep_share"), x], "kept_part"),
                             g.node("Mul", ["alpha", full], "projected_part")], "blended")
    g.node("Where", [pinned, "pin_values", blended], "corrected")
    g.node("Concat", distances, "distance", axis=1)

    def value_info(name: str, first: str, width: int | None) -> Any:
        shape: list[str | int] = [first, width] if width is not None else [1]
        return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)

    inputs = [value_info("weights", "N", N_CHANNELS)]
    inputs += [value_info(name, first, value.shape[1] if value.ndim == 2 else None)
               for name, (value, first) in OPTIONAL_INPUTS.items()]
    graph = helper.make_graph(
        g.nodes, "onmodel_projection", inputs,
        [helper.make_tensor_value_info("corrected", TensorProto.FLOAT, ["N", N_CHANNELS]),
         helper.make_tensor_value_info("distance", TensorProto.FLOAT, ["N", len(manifold.regions)])],
        initializer=g.inits)
    model = helper.make_model(graph, producer_name="onmodel", producer_version=__version__,
                              opset_imports=[helper.make_opsetid("", OPSET)],
                              doc_string="onmodel: projection of ARKit blendshape weights onto a learned manifold "
                                         "of natural faces")
    model.ir_version = 8  # what opset 17 shipped with; engines with older runtimes reject newer IR versions
    helper.set_model_props(model, {"onmodel.model_version": manifold.version,
                                   "onmodel.weights_sha256": str(manifold.manifest["weights_sha256"]),
                                   "onmodel.regions": ",".join(manifold.regions)})
    return model


def _region(g: _Graph, manifold: Manifold, j: int, region: str, index: np.ndarray, clipped: str, x: str, pin: str,
            distances: list[str]) -> str:
    """One region's corrected channels (N, m) of ``x`` (the pins written in); appends the distance (N, 1) of
    ``clipped`` (the input as it came) to ``distances``."""
    layers = manifold.layers(region)
    for i, (w, b, act) in enumerate(layers):
        if act not in _ACTIVATIONS:
            raise ValueError(f"region {region!r} layer {i}: activation {act!r} has no ONNX export")
        g.const(f"{region}.{i}.weight", w)
        g.const(f"{region}.{i}.bias", b)

    def chain(h: str, tag: str) -> str:
        for i, (*_, act) in enumerate(layers):
            h = g.node("Gemm", [h, f"{region}.{i}.weight", f"{region}.{i}.bias"], f"{region}.{tag}{i}.linear")
            h = g.node(_ACTIVATIONS[act], [h], f"{region}.{tag}{i}.{act}")
        return h

    gather = g.const(f"{region}.index", index.astype(np.int64))
    x_r = g.node("Gather", [x, gather], f"{region}.x", axis=1)
    p = chain(x_r, "")
    move = g.node("Sub", [p, x_r], f"{region}.move")
    distance = g.norm(move, f"{region}.pinned_distance")
    raw_r = g.node("Gather", [clipped, gather], f"{region}.raw", axis=1)
    distances.append(g.norm(g.node("Sub", [chain(raw_r, "raw."), raw_r], f"{region}.raw_move"), f"{region}.distance"))
    trust = manifold.trust
    estimated = p if trust is None else _estimated(g, trust, j, region, x_r, p, move, distance, chain)
    # What holds: the set channels where they are known, the guess where not, and the pins always.
    held_set = g.node("Gather", ["set_channels", gather], f"{region}.set", axis=1)
    known = "set_known"
    unknown = g.node("Sub", [g.one, known], f"{region}.unknown")
    any_set = g.node("Cast", [g.node("Greater", [g.row_sum(held_set, f"{region}.set_count"), g.zero],
                                     f"{region}.any_set_b")], f"{region}.any_set", to=1)
    held = g.node("Mul", [known, held_set], f"{region}.known_held")
    weight = g.node("Mul", [known, any_set], f"{region}.known_weight")
    if trust is not None and trust.sparse is not None:
        guess_held, share = _guess(g, trust, region, x_r)
        held = g.node("Add", [held, g.node("Mul", [unknown, guess_held], f"{region}.guess_part")],
                      f"{region}.either_held")
        weight = g.node("Add", [weight, g.node("Mul", [unknown, share], f"{region}.share_part")],
                        f"{region}.either_weight")
    pin_r = g.node("Gather", [pin, gather], f"{region}.pin", axis=1)
    held = g.node("Max", [held, pin_r], f"{region}.held")
    pinned_region = g.node("Cast", [g.node("Greater", [g.row_sum(pin_r, f"{region}.pin_count"), g.zero],
                                           f"{region}.any_pin_b")], f"{region}.any_pin", to=1)
    weight = g.node("Max", [weight, pinned_region], f"{region}.weight")
    full_hold = g.node("GreaterOrEqual", [held, g.one], f"{region}.full_hold")
    y = x_r
    passes = COMPLETE_PASSES if trust is None else trust.complete_passes
    for k in range(passes):
        pk = chain(y, f"complete{k}.")
        y = g.lerp(pk, x_r, held, f"{region}.complete{k}")
    completed = g.node("Where", [full_hold, x_r, y], f"{region}.completed")
    out = g.lerp(estimated, completed, weight, f"{region}.blended")
    return g.node("Where", [full_hold, x_r, out], f"{region}.out")


def _estimated(g: _Graph, trust: Any, j: int, region: str, x_r: str, p: str, move: str, distance: str,
               chain: Any) -> str:
    """The estimated face's correction: the target (beyond ``far``, P applied ``far_passes`` times), the gate."""
    if trust.far_passes > 1:
        target = p
        for k in range(1, trust.far_passes):
            target = chain(target, f"pass{k}.")
        far = g.scalar(f"{region}.far", float(trust.far[j]))
        blend = g.scalar(f"{region}.far_blend", float(FAR_BLEND * trust.far[j]))
        share = g.clip01(g.node("Div", [g.node("Sub", [distance, far], f"{region}.beyond"), blend],
                                f"{region}.far_ratio"), f"{region}.far_share")
        extra = g.node("Mul", [share, g.node("Sub", [target, p], f"{region}.far_step")], f"{region}.far_move")
        move = g.node("Add", [move, extra], f"{region}.target_move")
        d = g.norm(move, f"{region}.target")
    else:
        d = distance
    gate = g.gate(trust.gate, d, g.scalar(f"{region}.band", float(trust.band[j])), trust.full, f"{region}.gate")
    return g.node("Add", [x_r, g.node("Mul", [gate, move], f"{region}.scaled")], f"{region}.estimated")


def _guess(g: _Graph, trust: Any, region: str, x_r: str) -> tuple[str, str]:
    """Manifold._guess_held on one region: (held share per channel, partial share of the region)."""
    lo, hi = trust.active
    few, many = trust.sparse
    active = g.clip01(g.node("Div", [g.node("Sub", [x_r, g.scalar(f"{region}.active_lo", lo)], f"{region}.above"),
                                     g.scalar(f"{region}.active_span", hi - lo)], f"{region}.active_ratio"),
                      f"{region}.active")
    count = g.row_sum(active, f"{region}.count")
    partial = g.clip01(g.node("Div", [g.node("Sub", [g.scalar(f"{region}.many", many), count],
                                             f"{region}.below_many"),
                                      g.scalar(f"{region}.sparse_span", many - few)], f"{region}.partial_ratio"),
                       f"{region}.partial")
    share = g.node("Mul", [partial, g.node("Min", [count, g.one], f"{region}.some")], f"{region}.share")
    return g.node("Mul", [active, share], f"{region}.guess_held"), share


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
