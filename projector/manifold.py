"""The run-time projection onto the manifold of natural faces (numpy only: no torch, no scikit-learn).

Each projected region R has its own autoencoder, ``P_R = decode_R ∘ encode_R``; gaze channels pass through. In the
estimator vocabulary of STYLE.md, ``encode`` is transform, ``decode`` inverse_transform and ``project`` their
composition on the full 52-channel face.

Fast path. A single frame costs a chain of a few tiny matmuls, so numpy's per-call overhead (~0.3–0.5 µs) is the
whole budget. At load time the regions are fused into one block-diagonal chain and everything else is folded into
matrices too:

* the gather of a region's channels out of the 52-vector is the first matrix's zero rows;
* biases ride on a constant 1 carried through every layer (ReLU keeps 1 as 1);
* the sigmoid is ``0.5 + 0.5·tanh(a/2)``: the ``/2`` is folded into the last layer, the affine ``0.5·t + 0.5`` and
  the scatter back into canonical order, with the gaze channels copied straight from the input, are one last matmul
  over a workspace ``[tanh outputs | clipped x | 1]``.

So a frame is: clip (2 ufuncs), per layer one ``np.dot`` (+ one in-place ReLU), one ``tanh``, one ``np.dot`` — all
into preallocated buffers. Batches run the same code on 2-D buffers.

Set and estimated channels. A person *sets* a channel (a held studio slider, a gamepad axis, a MIDI fader, a pin);
a model *estimates* it (the webcam, a captured take). ``set_channels`` says which is which, per channel and face.

Estimated faces: the trust region. ``P`` alone would pull every face onto the decoder's surface. A bundle whose
manifest has a ``projection`` section (written by training; see :class:`TrustRegion`) uses a trust region instead:
per region, with ``d = ‖x_R − T(x)_R‖``, the output is ``x + g(d)·(T(x) − x)``, where the target ``T`` is ``P`` for
most faces and ``P`` applied ``far_passes`` times for faces beyond the ``far`` distance (a random face needs more than
one pass to reach the data; the target slides from one to the other over a quarter of ``far``, so the output stays
continuous), and the gate ``g`` is 0 inside the natural band calibrated on held-out natural frames, so natural faces
pass through untouched:

* ``soft``: ``g = max(0, 1 − band/d)``: the output is the point nearest ``x`` within ``band`` of the target;
* ``ramp``: ``g = clip((d/band − 1)/(full − 1), 0, 1)``: full correction from ``full`` bands on.

Either way a corrected face lies (to first order) within the band, so a second pass leaves it where it is.

Set channels: the completion. A region holding a set (or pinned) channel is completed around it: ``complete_passes``
times, apply ``P`` and write the set values back. The set channels hold exactly; the rest of the region settles on
the autoencoder's natural face that agrees with them (its masking corruption taught it what goes with a few
channels: a lone ``jawForward`` opens the jaw). Regions without a set channel are estimated faces.

Unknown intent. Without ``set_channels``, a region with one to ``partial.sparse[0]`` active channels (every natural
frame of the corpus has more) is taken for a device's partial face whose active channels are set; from
``sparse[1]`` on, or with none active, it is an estimated face. Soft counts and soft activity (``partial.active``)
blend the two, so the output stays continuous in the input.

Bundles without a ``projection`` section project with ``P`` alone (and complete set channels the same way).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from onmodel.errors import BundleError
from onmodel.projector.bundle import DEFAULT_MODEL_DIR, load_bundle
from onmodel.schema import INDEX, N_CHANNELS, index_of

log = logging.getLogger(__name__)

MODES = ("project", "off", "blend")
#: Passes of (P, write the set and pinned channels back) that complete a face, unless the manifest says otherwise.
COMPLETE_PASSES = 3
#: Beyond ``far`` the target slides from one pass to ``far_passes`` over this fraction of ``far``.
FAR_BLEND = 0.25

_F32 = np.float32
#: One frame through the gate: (the corrected face, the input's distance per region, whether it moved).
_Gated = tuple[np.ndarray, np.ndarray, bool]


@dataclass(frozen=True)
class TrustRegion:
    """How far a face may be from the manifold and still pass through: the manifest's ``projection`` section.

    ``band`` and ``far`` are per-region distances (regions in manifest order); ``gate`` is one of :data:`GATES`.
    """

    gate: str
    band: np.ndarray       # (n_regions,) float32: a face within this distance of its target is natural
    far: np.ndarray        # (n_regions,) float32: beyond this distance the target is P applied far_passes times
    far_passes: int
    # When nobody says which channels are set (see the module docstring): a channel counts as active from
    # ``active[0]`` (0) to ``active[1]`` (1), linearly; a region with at most ``sparse[0]`` active channels is a
    # device's partial face whose active channels are taken as set, with ``sparse[1]`` or more an estimated face.
    sparse: tuple[float, float] | None = None
    active: tuple[float, float] = (0.02, 0.08)
    full: float = 2.0  # the ramp gate reaches full correction at this many bands (1 < full <= 2 keeps idempotence)
    complete_passes: int = COMPLETE_PASSES  # passes of (P, write the set channels back) that complete a face

    @property
    def band_list(self) -> list[float]:
        return self._lists[0]

    @property
    def far_list(self) -> list[float]:
        return self._lists[1]

    @functools.cached_property
    def _lists(self) -> tuple[list[float], list[float]]:
        return self.band.tolist(), self.far.tolist()

    @functools.cached_property
    def active_ramp(self) -> tuple[np.ndarray, np.ndarray]:
        """``active`` as ``np.interp``'s (xp, fp) arrays, built once: converting the tuples is a third of the call."""
        return np.array(self.active, np.float64), np.array((0.0, 1.0))

    @functools.cached_property
    def active_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``active`` as two (52,) float32 arrays: a ufunc takes them faster than Python floats."""
        return np.full(N_CHANNELS, self.active[0], _F32), np.full(N_CHANNELS, self.active[1], _F32)

    @classmethod
    def from_manifest(cls, section: Mapping[str, Any] | None, regions: tuple[str, ...]) -> TrustRegion | None:
        """The trust region of a checked manifest's ``projection`` section; None for ``P`` alone."""
        if not section or section.get("operator") != "trust_region":
            return None
        partial = section.get("partial")
        trust = cls(gate=str(section["gate"]),
                    band=np.array([section["natural_band"][r] for r in regions], _F32),
                    far=np.array([section["far"][r] for r in regions], _F32),
                    far_passes=int(section["far_passes"]), full=float(section.get("full", 2.0)),
                    complete_passes=int(section.get("complete_passes", COMPLETE_PASSES)))
        if not partial:
            return trust
        return dataclasses.replace(trust, sparse=(float(partial["sparse"][0]), float(partial["sparse"][1])),
                                   active=(float(partial["active"][0]), float(partial["active"][1])))


@dataclass(frozen=True)
class _Region:
    name: str
    index: np.ndarray                                 # (m,) channel indices into the 52-vector
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]  # (W (in, out), b (out,)) float32, forward order
    encoder_layers: int
    hidden_activation: str                            # "relu" or "linear"; the last layer is sigmoid


@dataclass(frozen=True)
class _Group:
    """Regions of equal depth and activation, fused into one block-diagonal chain."""

    hidden: tuple[np.ndarray, ...]  # augmented (in+1, out+1) matrices; the first reads [x (52) | 1]
    last: np.ndarray                # (h+1, n_out): pre-activations / 2 of the group's region channels
    relu: bool
    slot: slice                     # where the group's tanh outputs go in the workspace


class _Workspace:
    """Preallocated buffers for one frame ``(width,)`` or a batch ``(n, width)``, and the forward pass over them as
    a flat program of ``(numpy function, args)`` steps, every output written in place."""

    def __init__(self, manifold: Manifold, n: int | None) -> None:
        lead: tuple[int, ...] = () if n is None else (n,)
        s = manifold._n_slots
        self.buf = np.empty(lead + (s + N_CHANNELS + 1,), _F32)
        self.buf[..., -1] = 1.0
        self.x = self.buf[..., s:s + N_CHANNELS]
        self.diff = np.empty(lead + (N_CHANNELS,), _F32)
        # Moves x -> P(x) and P(x) -> P(P(x)) for project_with_distance, and the same as one 2-D matrix.
        moves = np.empty((2,) + lead + (N_CHANNELS,), _F32)
        self.move_in, self.move_out, self.moves_2d = moves[0], moves[1], moves.reshape(-1, N_CHANNELS)
        steps: list[tuple[Any, tuple[np.ndarray, ...]]] = []
        for g in manifold._groups:
            h = self.buf[..., s:]  # [x | 1]
            for w in g.hidden:
                out = np.empty(lead + (w.shape[1],), _F32)
                steps.append((np.dot, (h, w, out)))
                if g.relu:
                    steps.append((np.fmax, (out, np.zeros(w.shape[1], _F32), out)))
                h = out
            pre = np.empty(lead + (g.last.shape[1],), _F32)
            steps.append((np.dot, (h, g.last, pre)))
            steps.append((np.tanh, (pre, self.buf[..., g.slot])))
        self.run = _runner(tuple(steps), self.x, self.buf, manifold._out)
        # The trust region's buffers: per channel and per region.
        r = len(manifold.regions)
        self.xc, self.move, self.sq, self.spread = (np.empty(lead + (N_CHANNELS,), _F32) for _ in range(4))
        self.gate = np.empty(lead + (r,), _F32)
        self.far = np.empty(lead + (r,), bool)  # beyond the far distance
        # One frame's squared move and its channels' clamped activity (the partial-face test): one matmul's rows.
        self.sq_active = np.empty((2, N_CHANNELS), _F32)
        self.sq_row, self.active_row = self.sq_active


class Manifold:
    """A loaded model bundle and its projection operator. Build with :meth:`load`.

    Arrays are float32, canonical ARKit order: a face is ``(52,)`` or a batch ``(n, 52)``. Inputs are clipped to
    [0, 1] first (NaN counts as 0). Single frames use per-thread buffers, so one instance serves several threads.
    """

    def __init__(self, manifest: dict[str, Any], weights: Mapping[str, list[tuple[np.ndarray, np.ndarray]]],
                 path: Path | None = None) -> None:
        self.manifest = manifest
        self.path = path
        self._weights = weights
        self.version: str = str(manifest["weights_sha256"])[:12]
        self._regions = {
            r["name"]: _Region(name=r["name"], index=np.array([INDEX[c] for c in r["channels"]], dtype=np.intp),
                               layers=tuple(weights[r["name"]]), encoder_layers=int(r["encoder_layers"]),
                               hidden_activation=r["layers"][0]["activation"])
            for r in manifest["regions"]
        }
        self.regions: tuple[str, ...] = tuple(self._regions)
        self.trust = TrustRegion.from_manifest(manifest.get("projection"), self.regions)
        self._build_fused()
        self._local = threading.local()

    @classmethod
    def load(cls, path: str | Path | None = None) -> Manifold:
        """Load a bundle directory; ``None`` loads the committed default model."""
        if path is None:
            if not (DEFAULT_MODEL_DIR / "manifest.json").exists():
                raise BundleError(f"{DEFAULT_MODEL_DIR}: the default model is missing; train one with "
                                  "`onmodel train` or name a model directory")
            path = DEFAULT_MODEL_DIR
        manifest, weights = load_bundle(path)
        log.debug("loaded manifold %s from %s", manifest["weights_sha256"][:12], path)
        return cls(manifest, weights, Path(path))

    def with_projection(self, projection: Mapping[str, Any] | None) -> Manifold:
        """The same weights under another ``projection`` section (None: the autoencoders alone), for comparisons."""
        manifest = {k: v for k, v in self.manifest.items() if k != "projection"}
        if projection is not None:
            manifest["projection"] = dict(projection)
        return Manifold(manifest, self._weights, self.path)

    # --- per-region maps -------------------------------------------------------------------------------------------

    def region_indices(self, region: str) -> np.ndarray:
        """Channel indices (m,) of ``region`` into the 52-vector."""
        return self._region(region).index.copy()

    def latent_dim(self, region: str) -> int:
        """Size k of ``region``'s latent code."""
        reg = self._region(region)
        return int(reg.layers[reg.encoder_layers - 1][0].shape[1])

    def layers(self, region: str) -> list[tuple[np.ndarray, np.ndarray, str]]:
        """``region``'s layers as (W (in, out), b (out,), activation), forward order (copies)."""
        reg = self._region(region)
        acts = [reg.hidden_activation] * (len(reg.layers) - 1) + ["sigmoid"]
        return [(w.copy(), b.copy(), a) for (w, b), a in zip(reg.layers, acts, strict=True)]

    def encode(self, x: Any, region: str) -> np.ndarray:
        """Full face (52,) or (n, 52) -> ``region``'s latent code (k,) or (n, k)."""
        reg = self._region(region)
        h = _clip(_as_faces(x)).astype(_F32, copy=False)[..., reg.index]
        return _run(h, reg.layers[:reg.encoder_layers], reg.hidden_activation, last_sigmoid=False)

    def decode(self, z: Any, region: str) -> np.ndarray:
        """Latent code (k,) or (n, k) -> ``region``'s channels (m,) or (n, m), in ``region_indices`` order."""
        reg = self._region(region)
        z = np.asarray(z, dtype=_F32)
        if z.shape[-1:] != (self.latent_dim(region),) or z.ndim not in (1, 2):
            raise ValueError(f"latent codes of {region!r} must be (k,) or (n, k) with k={self.latent_dim(region)}, "
                             f"got {z.shape}")
        return _run(z, reg.layers[reg.encoder_layers:], reg.hidden_activation, last_sigmoid=True)

    # --- the projection --------------------------------------------------------------------------------------------

    def project(self, x: Any, mode: str = "project", alpha: float = 1.0,
                pins: Mapping[str, float] | None = None, *, set_channels: Any = None) -> np.ndarray:
        """The corrected face, same shape as ``x`` ((52,) or (n, 52)), float32 in [0, 1].

        ``mode``: "project" (the operator of the module docstring), "off" (``x`` clipped), "blend"
        (``(1 - alpha)·x + alpha·project(x)``). ``pins`` {ARKit name: value in [0, 1]}: those channels keep their
        values exactly and the rest of their region settles on a natural face that agrees. Gaze passes through.
        ``set_channels``: bool, broadcastable to ``x`` ((52,) or (n, 52)), ARKit order: True where a person set the
        channel directly (it holds), False where a model estimated it (denoised); None: unknown, a sparse face's
        active channels count as set.
        """
        if set_channels is not None:
            x = _as_faces(x)
            mask = _check_set(set_channels, x)
            if mode == "project" and not pins and _none_set(mask):  # a model's face: estimated, nothing guessed
                return self._operate(self._workspace(x), x, guess=False)[0]
            return self._correct(x, mode, alpha, pins, mask)[0]
        if mode == "project" and not pins:
            if self.trust is None and type(x) is np.ndarray and x.shape == _FRAME:  # the daemon's case, bare P
                try:
                    return self._local.ws.run(x)
                except AttributeError:  # first frame of this thread
                    pass
            x = _as_faces(x)
            return self._operate(self._workspace(x), x)[0]
        return self._correct(_as_faces(x), mode, alpha, pins)[0]

    def project_raw(self, x: Any) -> np.ndarray:
        """``P(x)``, the autoencoders alone (no trust region): what the distance to the manifold measures against."""
        x = _as_faces(x)
        return self._forward(self._workspace(x), x)

    def distance(self, x: Any) -> np.ndarray:
        """Distance to the manifold per region, ``‖x_R − P_R(x)‖``: (n_regions,) or (n, n_regions)."""
        x = _as_faces(x)
        ws = self._workspace(x)
        y = self._forward(ws, x)
        return self._distance(ws, y)

    def natural_band(self) -> np.ndarray | None:
        """Per region (n_regions,), the distance up to which a face counts as natural (calibrated on held-out natural
        frames); None for a bundle without a trust region."""
        return None if self.trust is None else self.trust.band.copy()

    def is_natural(self, distance: Any) -> np.ndarray:
        """Whether faces with these per-region distances ((n_regions,) or (n, n_regions)) are natural in every
        region; a bundle without a natural band says False."""
        d = np.asarray(distance, dtype=_F32)
        if self.trust is None:
            return np.zeros(d.shape[:-1], dtype=bool)
        return np.all(d <= self.trust.band, axis=-1)

    def project_with_distance(self, x: Any, mode: str = "project", alpha: float = 1.0,
                              pins: Mapping[str, float] | None = None, *, set_channels: Any = None
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(corrected, distance of ``x``, distance of corrected): the daemon's one call per frame. Arguments as
        :meth:`project`."""
        x = _as_faces(x)
        ws = self._workspace(x)
        if mode == "project" and not pins and self.trust is None and set_channels is None:
            # Both distances in one go: the two moves, squared, summed per region by one matmul, square-rooted.
            y = ws.run(x)
            np.subtract(ws.x, y, out=ws.move_in)
            np.subtract(y, ws.run(y), out=ws.move_out)
            moves = ws.moves_2d
            np.multiply(moves, moves, out=moves)
            d = np.sqrt(np.dot(moves, self._membership))
            if x.ndim == 2:
                d = d.reshape(2, len(x), len(self.regions))
            return y, d[0], d[1]
        mask = None if set_channels is None else _check_set(set_channels, x)
        if mode == "project" and not pins and (mask is None or _none_set(mask)):
            corrected, d_in, moved = self._operate(ws, x, guess=mask is None)
            # A natural frame passes through untouched (every gate 0): its distance is the input's.
            return corrected, d_in, (self._distance(ws, ws.run(corrected)) if moved else d_in.copy())
        corrected, d_known = self._correct(x, mode, alpha, pins, mask)
        d_in = d_known if d_known is not None else self.distance(x)
        if mode == "off" and not pins:
            return corrected, d_in, d_in.copy()
        return corrected, d_in, self.distance(corrected)

    # --- internals -------------------------------------------------------------------------------------------------

    def _region(self, region: str) -> _Region:
        try:
            return self._regions[region]
        except KeyError:
            raise ValueError(f"unknown region {region!r}; this model projects {', '.join(self.regions)}") from None

    def _workspace(self, x: np.ndarray) -> _Workspace:
        if x.ndim == 2:
            return _Workspace(self, x.shape[0])
        ws: _Workspace | None = getattr(self._local, "ws", None)
        if ws is None:
            ws = self._local.ws = _Workspace(self, None)
        return ws

    def _build_fused(self) -> None:
        """Fuse regions of equal depth into block-diagonal augmented chains (see the module docstring)."""
        by_shape: dict[tuple[int, str], list[_Region]] = {}
        for reg in self._regions.values():
            by_shape.setdefault((len(reg.layers), reg.hidden_activation), []).append(reg)
        groups: list[_Group] = []
        order: list[np.ndarray] = []  # channel of each tanh output, workspace order
        offset = 0
        for (depth, act), regs in by_shape.items():
            hidden = []
            for i in range(depth - 1):
                ins = [N_CHANNELS] if i == 0 else [r.layers[i][0].shape[0] for r in regs]
                outs = [r.layers[i][0].shape[1] for r in regs]
                m = np.zeros((sum(ins) + 1, sum(outs) + 1), _F32)
                m[-1, -1] = 1.0  # carry the constant 1
                row = col = 0
                for r, n_out in zip(regs, outs, strict=True):
                    w, b = r.layers[i]
                    rows = r.index if i == 0 else np.arange(row, row + w.shape[0])
                    m[rows, col:col + n_out] = w
                    m[-1, col:col + n_out] = b
                    col += n_out
                    row += w.shape[0]
                hidden.append(m)
            n_out = sum(len(r.index) for r in regs)
            last = np.zeros((hidden[-1].shape[1], n_out), _F32)
            row = col = 0
            for r in regs:
                w, b = r.layers[-1]
                last[row:row + w.shape[0], col:col + w.shape[1]] = 0.5 * w
                last[-1, col:col + w.shape[1]] = 0.5 * b
                row += w.shape[0]
                col += w.shape[1]
            groups.append(_Group(tuple(hidden), last, act == "relu", slice(offset, offset + n_out)))
            order.extend(r.index for r in regs)
            offset += n_out
        self._groups = tuple(groups)
        self._n_slots = offset
        # Output matrix over the workspace [tanh outputs | x | 1] -> canonical 52-vector.
        out = np.zeros((offset + N_CHANNELS + 1, N_CHANNELS), _F32)
        projected = np.concatenate(order)
        out[np.arange(offset), projected] = 0.5
        out[-1, projected] = 0.5
        passthrough = np.setdiff1d(np.arange(N_CHANNELS), projected)
        out[offset + passthrough, passthrough] = 1.0
        self._out = out
        self._membership = np.zeros((N_CHANNELS, len(self.regions)), _F32)
        for j, reg in enumerate(self._regions.values()):
            self._membership[reg.index, j] = 1.0
        self._membership_t = np.ascontiguousarray(self._membership.T)
        # A frame's partial-face test sums its channels clamped to the activity ramp [lo, hi] per region: a region of
        # n channels with `many` active ones sums to lo·n + (hi − lo)·many, below which it is partial.
        self._partial_below: list[float] = []
        if self.trust is not None and self.trust.sparse is not None:
            (lo, hi), many = self.trust.active, self.trust.sparse[1]
            self._partial_below = [lo * len(reg.index) + (hi - lo) * many for reg in self._regions.values()]

    def _forward(self, ws: _Workspace, x: np.ndarray) -> np.ndarray:
        """P(clip(x)) into a fresh array; leaves clip(x) in ``ws.x``."""
        return ws.run(x)

    def _distance(self, ws: _Workspace, y: np.ndarray) -> np.ndarray:
        """Per-region ‖ws.x − y‖ (ws.x holds the clipped input of the last forward)."""
        d = np.subtract(ws.x, y, out=ws.diff)
        np.multiply(d, d, out=d)
        return np.sqrt(np.dot(d, self._membership))

    def _operate(self, ws: _Workspace, x: np.ndarray, guess: bool = True) -> tuple[np.ndarray, np.ndarray, bool]:
        """The operator on clip(x) with no channel known to be set (module docstring): (the corrected face, the
        per-region distance ‖x − P(x)‖, whether it moved at all — False only for a frame every gate left
        untouched). ``guess``: nobody said, so a partial face's active channels count as set; without it every
        region is an estimated face."""
        trust = self.trust
        p = ws.run(x)
        if trust is not None and x.ndim == 1:
            done = self._gate_frame(ws, p, trust, partial=guess)
            if done is not None:
                return done
            # A partial face (the guess): held and weights first, so the estimate skips what the completion replaces.
            xc = ws.x.copy()
            held, weight = self._guess_held(xc, trust)
            y, d_in, _ = cast(_Gated, self._gate_frame(ws, p, trust, partial=False, settled=weight))
        else:
            y, d_in = self._estimate(ws, p)
            if not (guess and trust is not None and trust.sparse is not None):
                return y, d_in, True
            xc = ws.xc.copy()
            held, weight = self._guess_held(xc, trust)
        if weight.any():
            y = self._blend_completion(ws, xc, y, held, weight, p)
        return y, d_in, True

    def _estimate(self, ws: _Workspace, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the estimated face's correction, ‖x − P(x)‖ per region) given ``p = ws.run(x)`` just run: the trust
        region of the module docstring, or ``P`` alone without one. Leaves clip(x) in ``ws.xc``."""
        trust = self.trust
        m, mt = self._membership, self._membership_t
        xc, move = ws.xc, ws.move
        np.copyto(xc, ws.x)
        np.subtract(p, xc, out=move)
        d_in = np.sqrt(np.dot(np.multiply(move, move, out=ws.sq), m))
        if trust is None:
            return p, d_in
        d = d_in
        if trust.far_passes > 1 and np.greater(d_in, trust.far, out=ws.far).any():
            target = p
            for _ in range(trust.far_passes - 1):
                target = ws.run(target)
            # The target slides from P(x) to the last pass over FAR_BLEND·far, so the output stays continuous.
            share = np.fmin(np.fmax((d_in - trust.far) / (FAR_BLEND * trust.far), 0.0), 1.0).astype(_F32)
            move += np.dot(share, mt) * (target - p)
            d = np.sqrt(np.dot(np.multiply(move, move, out=ws.sq), m))
        gate = _gate(trust.gate, d, trust.band, trust.full, ws.gate)
        return np.add(xc, np.multiply(np.dot(gate, mt, out=ws.spread), move, out=ws.spread)), d_in

    def _gate_frame(self, ws: _Workspace, p: np.ndarray, trust: TrustRegion, partial: bool = True,
                    settled: np.ndarray | None = None) -> _Gated | None:
        """:meth:`_operate` for one estimated frame, given ``p = ws.run(x)`` just run, with the per-region
        arithmetic on Python floats (a frame has 2 regions: numpy's per-call overhead, several times larger on the
        caches a 60 Hz daemon finds cold between frames, would be most of the cost); None (with ``partial``, the
        unknown-intent guess) for a face with a partial region, which takes the general path. ``settled``: per
        region, the weight of a completion that will replace this estimate (a region at 1 needs no far target).
        Leaves clip(x) in ``ws.x``."""
        xc, move = ws.x, np.subtract(p, ws.x, out=ws.move)
        np.multiply(move, move, out=ws.sq_row)
        if partial and trust.sparse is not None:
            # The clamped activity (see _partial_below) rides along the distance's matmul as a second row (each
            # numpy call is a good part of a frame's cost).
            lo, hi = trust.active_bounds
            np.fmin(np.fmax(xc, lo, out=ws.active_row), hi, out=ws.active_row)
            sums = np.dot(ws.sq_active, self._membership)
            for total, below in zip(sums[1].tolist(), self._partial_below, strict=True):
                if total < below:
                    return None
            d2 = sums[0]
        else:
            d2 = np.dot(ws.sq_row, self._membership)
        d = np.sqrt(d2, out=d2)
        dl = d.tolist()
        if trust.far_passes > 1:
            for dj, far in zip(dl, trust.far_list, strict=True):
                if dj > far:  # the common case (nothing far) pays for this loop only
                    if settled is None or any(a > b and w < 1.0 for a, b, w in
                                              zip(dl, trust.far_list, settled.tolist(), strict=True)):
                        dl = self._slide_to_far_target(ws, p, trust, dl)
                    break
        gate = ws.gate
        moved = False
        for j, dj in enumerate(dl):
            gate[j] = g = _gate_of(trust.gate, dj, trust.band_list[j], trust.full)
            moved = moved or g > 0.0
        if not moved:
            return xc.copy(), d, False
        return np.add(xc, np.multiply(np.dot(gate, self._membership_t, out=ws.spread), move, out=ws.spread)), d, True

    def _slide_to_far_target(self, ws: _Workspace, p: np.ndarray, trust: TrustRegion, d: list[float]
                             ) -> list[float]:
        """For one frame beyond the far distance (per-region distances ``d``), :meth:`_estimate`'s far target on
        Python floats: ``ws.move`` (``P(x) − x``) slides toward ``P`` applied ``far_passes`` times; returns the
        per-region lengths of the new move. ``ws.x`` still holds clip(x) afterwards."""
        np.copyto(ws.xc, ws.x)  # the passes run in the same workspace
        target = p
        for _ in range(trust.far_passes - 1):
            target = ws.run(target)
        np.copyto(ws.x, ws.xc)
        # The target slides from P(x) to the last pass over FAR_BLEND·far, so the output stays continuous.
        share = ws.gate
        for j, (dj, far) in enumerate(zip(d, trust.far_list, strict=True)):
            share[j] = min(max((dj - far) / (FAR_BLEND * far), 0.0), 1.0)
        step = np.subtract(target, p, out=ws.sq)
        np.add(ws.move, np.multiply(np.dot(share, self._membership_t, out=ws.spread), step, out=step), out=ws.move)
        d2 = np.dot(np.multiply(ws.move, ws.move, out=ws.sq), self._membership)
        return np.sqrt(d2, out=d2).tolist()

    def _guess_held(self, xc: np.ndarray, trust: TrustRegion) -> tuple[np.ndarray, np.ndarray]:
        """What is taken as set when nobody says: (per channel, how much it holds (…, 52) in [0, 1]; per region,
        how much of a partial face it is (…, n_regions)). A region with a few active channels (at least one) is a
        device's partial face whose active channels are set; soft counts and soft activity keep the output
        continuous."""
        few, many = trust.sparse  # type: ignore[misc]
        active = np.interp(xc, *trust.active_ramp).astype(_F32)
        count = np.dot(active, self._membership)
        # A region with nothing active is no device's partial face: it is estimated (a neutral region stays).
        share = (np.clip((many - count) / (many - few), 0.0, 1.0) * np.fmin(count, 1.0)).astype(_F32)
        return active * np.dot(share, self._membership_t), share

    def _complete(self, ws: _Workspace, xc: np.ndarray, held: np.ndarray, first: np.ndarray) -> np.ndarray:
        """Complete ``xc`` around its held channels (weights in [0, 1]), given ``first = P(xc)``: the passes of
        the module docstring, each applying ``P`` and writing the held share of the input back, so the rest of each
        region settles on the autoencoder's natural face that agrees with the held values. Fully held channels come
        out exactly as they went in."""
        passes = COMPLETE_PASSES if self.trust is None else self.trust.complete_passes
        back = np.subtract(xc, first)
        y = np.add(first, np.multiply(held, back, out=back), out=back)
        for _ in range(passes - 1):
            p = ws.run(y)
            y = np.add(p, np.multiply(held, np.subtract(xc, p, out=y), out=y), out=y)
        np.copyto(y, xc, where=held >= 1.0)
        return y

    def _blend_completion(self, ws: _Workspace, xc: np.ndarray, estimated: np.ndarray, held: np.ndarray,
                          weight: np.ndarray, first: np.ndarray) -> np.ndarray:
        """``estimated`` with each region moved ``weight`` (…, n_regions) of the way to the completion around
        ``held`` (``first = P(xc)``)."""
        completed = self._complete(ws, xc, held, first)
        y = np.add(estimated, np.multiply(np.dot(weight, self._membership_t), np.subtract(completed, estimated)))
        np.copyto(y, xc, where=held >= 1.0)
        return y.astype(_F32, copy=False)

    def _correct(self, x: np.ndarray, mode: str, alpha: float, pins: Mapping[str, float] | None,
                 set_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """The corrected face for any mode, pins and set channels (the general path of :meth:`project`), and the
        input's per-region distance when the pins left it as it came (None otherwise, and in "off" mode)."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {', '.join(MODES)}")
        if mode == "blend":
            alpha = _check_alpha(alpha)
        pin_index, pin_values = _check_pins(pins)
        xc = _clip(x).astype(_F32)
        xc[..., pin_index] = pin_values
        if mode == "off":
            return xc, None
        ws = self._workspace(xc)
        pinned = np.zeros(xc.shape, _F32)
        pinned[..., pin_index] = 1.0
        if set_mask is None and not pin_index.size:
            projected, d_in, _ = self._operate(ws, xc)
        else:
            p = ws.run(xc)
            trust = self.trust
            if set_mask is not None:
                held = np.broadcast_to(set_mask, xc.shape).astype(_F32)
                weight = (np.dot(held, self._membership) > 0.0).astype(_F32)
            elif trust is not None and trust.sparse is not None:
                held, weight = self._guess_held(xc, trust)
            else:
                held, weight = pinned, np.zeros(xc.shape[:-1] + (len(self.regions),), _F32)
            if pin_index.size:
                np.fmax(held, pinned, out=held)
                np.fmax(weight, (np.dot(pinned, self._membership) > 0.0).astype(_F32), out=weight)
            # The estimate of a region the completion replaces whole needs no far target (frames: not computed).
            frame = None
            if trust is not None and xc.ndim == 1:
                frame = self._gate_frame(ws, p, trust, partial=False, settled=weight)
            estimated, d_in = frame[:2] if frame is not None else self._estimate(ws, p)
            projected = self._blend_completion(ws, xc, estimated, held, weight, p)
        d_known = None if pin_index.size else d_in
        if mode == "project":
            return projected, d_known
        out = ((1.0 - alpha) * xc + alpha * projected).astype(_F32)
        out[..., pin_index] = pin_values
        return out, d_known


_ZEROS52 = np.zeros(N_CHANNELS, _F32)
_ONES52 = np.ones(N_CHANNELS, _F32)
_FRAME = (N_CHANNELS,)
_fmax, _fmin, _dot = np.fmax, np.fmin, np.dot  # module globals: a little cheaper than np.<name> per call


def _runner(steps: tuple[tuple[Any, tuple[np.ndarray, ...]], ...], x_buf: np.ndarray, buf: np.ndarray,
            out: np.ndarray) -> Any:
    """The forward pass over one workspace as a closure (its arrays are cell variables: the cheapest lookups)."""
    def run(x: np.ndarray) -> np.ndarray:
        # fmax/fmin, unlike np.clip, send NaN to the bound, and cost one cheap ufunc call each.
        _fmax(x, _ZEROS52, x_buf)
        _fmin(x_buf, _ONES52, x_buf)
        for step, args in steps:
            step(*args)
        return _dot(buf, out)

    return run


def _as_faces(x: Any) -> np.ndarray:
    x = x if type(x) is np.ndarray else np.asarray(x, dtype=_F32)
    if x.shape[-1:] != (N_CHANNELS,) or x.ndim > 2:
        raise ValueError(f"faces must be (52,) or (n, 52), got shape {x.shape}")
    return x


def _clip(x: np.ndarray) -> np.ndarray:
    return np.fmin(np.fmax(x, 0.0), 1.0)


def _sigmoid(a: np.ndarray) -> np.ndarray:
    return 0.5 + 0.5 * np.tanh(0.5 * a)  # overflow-free form of 1 / (1 + exp(-a))


def _run(h: np.ndarray, layers: Any, hidden_activation: str, *, last_sigmoid: bool) -> np.ndarray:
    """Plain per-region forward through ``layers`` [(W, b)]; the final layer is sigmoid iff ``last_sigmoid``."""
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        if last_sigmoid and i == len(layers) - 1:
            h = _sigmoid(h)
        elif hidden_activation == "relu":
            h = np.maximum(h, 0.0)
    return h


def _gate_of(kind: str, d: float, band: float, full: float) -> float:
    """:func:`_gate` of one region, on floats."""
    g = 1.0 - band / max(d, 1e-12) if kind == "soft" else (d / band - 1.0) / (full - 1.0)
    return min(max(g, 0.0), 1.0)


def _gate(kind: str, d: np.ndarray, band: np.ndarray, full: float, out: np.ndarray) -> np.ndarray:
    """The share of the move a region at distance ``d`` from its target takes (module docstring), into ``out``."""
    if kind == "soft":
        np.divide(band, np.fmax(d, 1e-12, out=out), out=out)
        np.subtract(1.0, out, out=out)
    else:
        np.divide(d, band, out=out)
        np.multiply(np.subtract(out, 1.0, out=out), 1.0 / (full - 1.0), out=out)
    return np.fmin(np.fmax(out, 0.0, out=out), 1.0, out=out)


def _check_alpha(alpha: Any) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        a = float("nan")
    if not 0.0 <= a <= 1.0:
        raise ValueError(f"alpha must be a number in [0, 1], got {alpha!r}")
    return a


def _check_set(set_channels: Any, x: Any) -> np.ndarray:
    """``set_channels`` as a bool array broadcastable to the faces ``x``; ValueError naming the shapes."""
    mask = np.asarray(set_channels)
    if mask.dtype != bool:
        raise ValueError(f"set_channels must be a bool array, got dtype {mask.dtype}")
    shape = np.shape(x)
    if mask.shape == _FRAME or mask.shape == shape:  # the daemon's case, checked cheaply
        return mask
    try:
        np.broadcast_shapes(mask.shape, shape)
    except ValueError:
        raise ValueError(f"set_channels of shape {mask.shape} does not broadcast to faces of shape {shape}") from None
    if mask.ndim > len(shape):
        raise ValueError(f"set_channels of shape {mask.shape} has more dimensions than faces of shape {shape}")
    return mask


def _none_set(mask: np.ndarray) -> bool:
    """Whether the bool array ``mask`` is all False: ``not mask.any()``, for a quarter of the reduction's cost on the
    caches a 60 Hz daemon finds cold (any nonzero byte is a True)."""
    return int.from_bytes(mask.tobytes(), "little") == 0


def _check_pins(pins: Mapping[str, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """(indices, float32 values) of pins; ValueError naming a bad name or value."""
    if not pins:
        return np.zeros(0, np.intp), np.zeros(0, _F32)
    index, values = [], []
    for name, value in pins.items():
        i = index_of(name)
        v = float(value)
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"pin {name}={value!r}: value must be in [0, 1]")
        index.append(i)
        values.append(v)
    return np.array(index, np.intp), np.array(values, _F32)


