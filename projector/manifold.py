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

Pinned channels. Given pins ``{name: value}``, a region holding pins gets the on-manifold face ``decode(z)`` closest
to the input with the pins set, found in the region's latent space: Levenberg–Marquardt (damped Gauss–Newton) on
``Σ w_c (decode(z)_c − target_c)²`` with ``w = PIN_WEIGHT`` on pinned channels and 1 elsewhere, started at
``z = encode(target)``, using the decoder's exact Jacobian (hand-written forward-mode differentiation through the small
MLP). The search stays in the range the encoder produces (ReLU codes: ``z ≥ 0``, by projected steps), so ``decode(z)``
is a face the manifold really makes. The pinned values are then written back exactly; regions without pins are
projected as usual. This costs a few milliseconds per frame (tens of small numpy steps), against microseconds for a
plain projection.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.errors import BundleError
from onmodel.projector.bundle import DEFAULT_MODEL_DIR, load_bundle
from onmodel.schema import INDEX, N_CHANNELS, index_of

log = logging.getLogger(__name__)

MODES = ("project", "off", "blend")
#: Weight of a pinned channel against 1 for the others in the latent fit: the fit all but meets the pins, the rest of
#: the region follows the input as closely as the manifold allows.
PIN_WEIGHT = 100.0
#: Most Levenberg–Marquardt iterations of the pinned fit (on the default model 20 reach within ~2 % of the optimum
#: of the objective on held-out frames); it stops earlier once no frame improves.
PIN_ITERATIONS = 20

_F32 = np.float32


@dataclass(frozen=True)
class _Region:
    name: str
    index: np.ndarray                                 # (m,) channel indices into the 52-vector
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]  # (W (in, out), b (out,)) float32, forward order
    encoder_layers: int
    hidden_activation: str                            # "relu" or "linear"; the last layer is sigmoid
    layers64: tuple[tuple[np.ndarray, np.ndarray], ...]  # the same in float64, for the pinned fit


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


class Manifold:
    """A loaded model bundle and its projection operator. Build with :meth:`load`.

    Arrays are float32, canonical ARKit order: a face is ``(52,)`` or a batch ``(n, 52)``. Inputs are clipped to
    [0, 1] first (NaN counts as 0). Single frames use per-thread buffers, so one instance serves several threads.
    """

    def __init__(self, manifest: dict[str, Any], weights: Mapping[str, list[tuple[np.ndarray, np.ndarray]]],
                 path: Path | None = None) -> None:
        self.manifest = manifest
        self.path = path
        self.version: str = str(manifest["weights_sha256"])[:12]
        self._regions = {
            r["name"]: _Region(name=r["name"], index=np.array([INDEX[c] for c in r["channels"]], dtype=np.intp),
                               layers=tuple(weights[r["name"]]), encoder_layers=int(r["encoder_layers"]),
                               hidden_activation=r["layers"][0]["activation"],
                               layers64=tuple((w.astype(np.float64), b.astype(np.float64))
                                              for w, b in weights[r["name"]]))
            for r in manifest["regions"]
        }
        self.regions: tuple[str, ...] = tuple(self._regions)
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
                pins: Mapping[str, float] | None = None) -> np.ndarray:
        """The corrected face, same shape as ``x`` ((52,) or (n, 52)), float32 in [0, 1].

        ``mode``: "project" (onto the manifold), "off" (``x`` clipped), "blend" (``(1 - alpha)·x + alpha·project(x)``).
        ``pins`` {ARKit name: value in [0, 1]}: those channels keep their values exactly and the rest of their region
        becomes the closest on-manifold face to ``x`` that agrees (module docstring). Gaze passes through.
        """
        if mode == "project" and not pins:
            if type(x) is np.ndarray and x.shape == _FRAME:  # the daemon's case: skip all generality
                try:
                    return self._local.ws.run(x)
                except AttributeError:  # first frame of this thread
                    return self._forward(self._workspace(x), x)
            x = _as_faces(x)
            return self._forward(self._workspace(x), x)
        return self._correct(_as_faces(x), mode, alpha, pins)

    def distance(self, x: Any) -> np.ndarray:
        """Distance to the manifold per region, ``‖x_R − P_R(x)‖``: (n_regions,) or (n, n_regions)."""
        x = _as_faces(x)
        ws = self._workspace(x)
        y = self._forward(ws, x)
        return self._distance(ws, y)

    def project_with_distance(self, x: Any, mode: str = "project", alpha: float = 1.0,
                              pins: Mapping[str, float] | None = None
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(corrected, distance of ``x``, distance of corrected): the daemon's one call per frame."""
        x = _as_faces(x)
        ws = self._workspace(x)
        if mode == "project" and not pins:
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
        corrected = self._correct(x, mode, alpha, pins)
        d_in = self._distance(ws, self._forward(ws, x))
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

    def _forward(self, ws: _Workspace, x: np.ndarray) -> np.ndarray:
        """P(clip(x)) into a fresh array; leaves clip(x) in ``ws.x``."""
        return ws.run(x)

    def _distance(self, ws: _Workspace, y: np.ndarray) -> np.ndarray:
        """Per-region ‖ws.x − y‖ (ws.x holds the clipped input of the last forward)."""
        d = np.subtract(ws.x, y, out=ws.diff)
        np.multiply(d, d, out=d)
        return np.sqrt(np.dot(d, self._membership))

    def _correct(self, x: np.ndarray, mode: str, alpha: float, pins: Mapping[str, float] | None) -> np.ndarray:
        """The corrected face for any mode and pins (the general path of :meth:`project`)."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {', '.join(MODES)}")
        if mode == "blend":
            alpha = _check_alpha(alpha)
        pin_index, pin_values = _check_pins(pins)
        xc = _clip(x).astype(_F32)
        xc[..., pin_index] = pin_values
        if mode == "off":
            return xc
        projected = self._forward(self._workspace(xc), xc)
        for reg in self._regions.values():
            local = np.flatnonzero(np.isin(reg.index, pin_index))
            if local.size:
                projected[..., reg.index] = self._fit_pinned(reg, xc[..., reg.index], local)
        projected[..., pin_index] = pin_values
        if mode == "project":
            return projected
        out = ((1.0 - alpha) * xc + alpha * projected).astype(_F32)
        out[..., pin_index] = pin_values
        return out

    def _fit_pinned(self, reg: _Region, target: np.ndarray, pinned: np.ndarray) -> np.ndarray:
        """decode(z*) (…, m) for z* minimising Σ w (decode(z) − target)², w = PIN_WEIGHT on ``pinned`` (local)."""
        single = target.ndim == 1
        t = np.atleast_2d(target).astype(np.float64)
        w = np.ones(t.shape[1])
        w[pinned] = PIN_WEIGHT
        encoder, decoder = reg.layers64[:reg.encoder_layers], reg.layers64[reg.encoder_layers:]
        # The encoder's last activation bounds the latent space its codes live in (ReLU: z >= 0); the search stays
        # there, so decode(z) remains a face the manifold actually produces.
        nonneg = reg.hidden_activation == "relu"
        z = _run(t, encoder, reg.hidden_activation, last_sigmoid=False)
        y, jac = _decode_with_jacobian(z, decoder, reg.hidden_activation)
        loss = ((y - t) ** 2 * w).sum(axis=1)
        lam = np.full(len(z), 0.1)  # a cautious first step: the pins are often far from the start
        live = np.ones(len(z), dtype=bool)  # frames still improving; the others keep their z
        diag = np.arange(z.shape[1])
        for _ in range(PIN_ITERATIONS):
            jw = jac * w                                       # (n, k, m)
            a = jw @ jac.transpose(0, 2, 1)                    # (n, k, k) Gauss–Newton matrix
            g = (jw @ (y - t)[..., None])[..., 0]              # (n, k) half-gradient
            if nonneg:
                # Projected Gauss–Newton: a code at 0 whose gradient pushes it below 0 stays put this step.
                free = (z > 0.0) | (g <= 0.0)
                a *= free[:, :, None] & free[:, None, :]
                a[:, diag, diag] += ~free
                g *= free
            # Marquardt damping, scaled per latent axis, plus a ridge for axes a dead ReLU leaves flat.
            a[:, diag, diag] = a[:, diag, diag] * (1.0 + lam[:, None]) + 1e-9
            z_new = z - np.linalg.solve(a, g[..., None])[..., 0]
            if nonneg:
                np.maximum(z_new, 0.0, out=z_new)
            y_new, jac_new = _decode_with_jacobian(z_new, decoder, reg.hidden_activation)
            loss_new = ((y_new - t) ** 2 * w).sum(axis=1)
            better = live & (loss_new < loss)
            # Done: an accepted step that gained (almost) nothing, or damping so high no step is left to take.
            settled = better & (loss - loss_new <= 1e-4 * (1.0 + loss))
            z[better], y[better], jac[better] = z_new[better], y_new[better], jac_new[better]
            loss = np.where(better, loss_new, loss)
            lam = np.where(better, lam * 0.3, lam * 10.0)
            live &= ~settled & (lam <= 1e6)
            if not live.any():
                break
        out = y.astype(_F32)
        return out[0] if single else out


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


def _decode_with_jacobian(z: np.ndarray, layers: Any, hidden_activation: str) -> tuple[np.ndarray, np.ndarray]:
    """decode(z) (n, m) and its Jacobian (n, k, m), ``J[n, i, j] = ∂y_j/∂z_i``, by forward-mode differentiation
    through the decoder's layers [(W, b)] (hidden ``hidden_activation``, sigmoid output)."""
    h = z
    jac = np.eye(z.shape[1])[None]  # ∂h/∂z, (1 or n, k, width of h)
    for i, (w, b) in enumerate(layers):
        pre = h @ w + b
        jac = jac @ w  # ∂pre/∂z
        if i == len(layers) - 1:
            h = _sigmoid(pre)
            slope = h * (1.0 - h)
        elif hidden_activation == "relu":
            slope = (pre > 0).astype(pre.dtype)
            h = pre * slope
        else:
            h, slope = pre, np.ones_like(pre)
        jac = jac * slope[:, None, :]
    return h, jac


def _check_alpha(alpha: Any) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        a = float("nan")
    if not 0.0 <= a <= 1.0:
        raise ValueError(f"alpha must be a number in [0, 1], got {alpha!r}")
    return a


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


