"""The per-frame correction: optional One Euro smoothing, projection onto the manifold, distances before and after.

Which channels a person sets (the merged set mask, plus the pins in ``pinned`` mode) goes to the projection as its
``set_channels``: those hold, the rest is denoised. Unknown intent (no source said) lets the projection guess.

The model is swapped whole (:meth:`FrameFilter.swap_model`) between two frames, so a hot reload never drops or
half-processes one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from onmodel.daemon.config import FilterConfig, SmoothingConfig, validate_filter, validate_smoothing
from onmodel.daemon.merge import mask_to_bool
from onmodel.daemon.smoothing import OneEuroFilter
from onmodel.errors import BundleError
from onmodel.projector.manifold import Manifold
from onmodel.schema import mask_of
from onmodel.wire import MAX_REGIONS, Mode

_WIRE_MODE = {"off": Mode.OFF, "project": Mode.PROJECT, "blend": Mode.BLEND, "pinned": Mode.PINNED}


@dataclass(frozen=True)
class Corrected:
    """One filtered frame. Arrays: ``raw``/``corrected`` (52,) float32, distances (n_regions,) float32.
    ``set_mask``: the channels the projection held as set (None: intent unknown and nothing pinned)."""

    raw: np.ndarray
    corrected: np.ndarray
    distance_raw: np.ndarray
    distance_corrected: np.ndarray
    mode: Mode
    alpha: float
    set_mask: int | None = None


class FrameFilter:
    """Holds the model, the projection mode and the smoothing state of the output stream."""

    def __init__(self, manifold: Manifold, config: FilterConfig, smoothing: SmoothingConfig) -> None:
        self.swap_model(manifold)
        self.config = FilterConfig(**asdict(config))
        self.smoothing = SmoothingConfig(**asdict(smoothing))
        self._euro = self._make_euro()
        self._set_channels: tuple[int, np.ndarray] = (0, mask_to_bool(0))  # the last set mask, as bools

    # --- run-time settings (the control channel's "set" commands); each validates before it changes anything
    def set_mode(self, mode: str, alpha: float | None = None) -> None:
        alpha = self.config.alpha if alpha is None else alpha
        validate_filter(mode, alpha, self.config.pins)
        self.config.mode, self.config.alpha = mode, float(alpha)

    def set_pins(self, pins: dict[str, float]) -> None:
        validate_filter(self.config.mode, self.config.alpha, pins)
        self.config.pins = {k: float(v) for k, v in pins.items()}

    def set_smoothing(self, **changes: object) -> None:
        self._use_smoothing(self._smoothing_with(changes))

    def set_all(self, mode: str, alpha: float, pins: dict[str, float], smoothing: dict[str, object]) -> None:
        """Mode, alpha, pins and smoothing changes at once (a preset): all validated before any is applied."""
        validate_filter(mode, alpha, pins)
        candidate = self._smoothing_with(smoothing)
        self.config = FilterConfig(mode=mode, alpha=float(alpha),
                                   pins={k: float(v) for k, v in pins.items()})
        self._use_smoothing(candidate)

    def _smoothing_with(self, changes: dict[str, object]) -> SmoothingConfig:
        unknown = set(changes) - set(asdict(self.smoothing))
        if unknown:
            raise ValueError(f"unknown smoothing setting(s): {', '.join(sorted(unknown))}")
        candidate = SmoothingConfig(**{**asdict(self.smoothing), **changes})
        validate_smoothing(candidate)
        return candidate

    def _use_smoothing(self, candidate: SmoothingConfig) -> None:
        if candidate != self.smoothing:  # unchanged settings keep the filter's state: no restart, no jump
            self.smoothing = candidate
            self._euro = self._make_euro()

    def swap_model(self, manifold: Manifold) -> None:
        """Serve ``manifold`` from the next frame on; BundleError if the wire cannot carry its regions."""
        if len(manifold.regions) > MAX_REGIONS:
            raise BundleError(f"model {manifold.version} has {len(manifold.regions)} regions; the wire carries at "
                              f"most {MAX_REGIONS}")
        self.manifold = manifold
        band = manifold.natural_band()
        self._band = None if band is None else tuple(float(b) for b in band)

    def natural(self, distances: np.ndarray) -> bool | None:
        """Whether a face with these per-region distances is natural (None: the model has no natural band).

        :meth:`Manifold.is_natural` on plain floats, since it runs twice a frame: half its numpy cost (1.1 vs 2.1 µs).
        """
        if self._band is None:
            return None
        return all(float(d) <= b for d, b in zip(distances, self._band, strict=True))

    def state(self) -> dict[str, object]:
        band = self.manifold.natural_band()
        return {"mode": self.config.mode, "alpha": self.config.alpha, "pins": dict(self.config.pins),
                "smoothing": asdict(self.smoothing), "model": self.manifold.version,
                "regions": list(self.manifold.regions),
                # the distance up to which a face is natural, per region (None: the model has no trust region)
                "natural_band": None if band is None else dict(zip(self.manifold.regions, band.tolist(), strict=True))}

    # --- the frame path
    def __call__(self, x: np.ndarray, t_s: float, set_mask: int | None = None, keep: bool = True) -> Corrected:
        """Correct the merged face ``x`` (52,) float32 observed at ``t_s`` seconds; ``set_mask``: its channels a
        person sets (None: unknown). ``keep=False`` leaves the smoothing state as it was (a rehearsal)."""
        euro, stage = self._euro, self.smoothing.stage
        if euro is not None and stage == "before":
            x = euro(x, t_s, keep)
        cfg = self.config
        pins = cfg.pins if cfg.mode == "pinned" and cfg.pins else None
        manifold_mode = "project" if cfg.mode == "pinned" else cfg.mode
        held = set_mask
        if pins:  # pins are set channels too (the projection keeps them exactly)
            held = (set_mask or 0) | mask_of(pins)
        set_channels = None if set_mask is None else self._as_bools(held or 0)
        corrected, d_raw, d_corr = self.manifold.project_with_distance(x, mode=manifold_mode, alpha=cfg.alpha,
                                                                       pins=pins, set_channels=set_channels)
        if euro is not None and stage == "after":
            corrected = euro(corrected, t_s, keep)
            d_corr = self.manifold.distance(corrected)  # what goes out is the smoothed face: measure that
        return Corrected(raw=x, corrected=corrected, distance_raw=d_raw, distance_corrected=d_corr,
                         mode=_WIRE_MODE[cfg.mode], alpha=cfg.alpha, set_mask=held)

    def _as_bools(self, mask: int) -> np.ndarray:
        """``mask`` as (52,) bool, kept from the last frame (a source sets the same channels frame after frame)."""
        if self._set_channels[0] != mask:
            self._set_channels = (mask, mask_to_bool(mask))
        return self._set_channels[1]

    def _make_euro(self) -> OneEuroFilter | None:
        s = self.smoothing
        return OneEuroFilter(s.min_cutoff, s.beta, s.d_cutoff) if s.enabled else None
