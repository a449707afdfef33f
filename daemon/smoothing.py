"""The One Euro filter (Casiez, Roussel, Vogel: "1€ Filter: A Simple Speed-based Low-pass Filter for Noisy Input in
Interactive Systems", CHI 2012), vectorised over channels.

A first-order low-pass whose cutoff rises with speed: ``cutoff = min_cutoff + beta * |dx/dt|`` (the derivative itself
low-passed at ``d_cutoff``). Slow movement is smoothed hard (little jitter), fast movement passes (little lag).
"""

from __future__ import annotations

import math

import numpy as np


def smoothing_factor(dt: float, cutoff: np.ndarray | float) -> np.ndarray | float:
    """The exponential smoothing weight of a low-pass at ``cutoff`` Hz for a step of ``dt`` seconds."""
    tau = 1.0 / (2.0 * math.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """Filter (n,) vectors sampled at irregular times. Parameters in Hz (cutoffs) and seconds per unit (beta)."""

    def __init__(self, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0) -> None:
        if min_cutoff <= 0 or d_cutoff <= 0 or beta < 0:
            raise ValueError(f"need min_cutoff > 0, d_cutoff > 0, beta >= 0; got {min_cutoff}, {d_cutoff}, {beta}")
        self.min_cutoff, self.beta, self.d_cutoff = min_cutoff, beta, d_cutoff
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def reset(self) -> None:
        self._x = self._dx = self._t = None

    def __call__(self, x: np.ndarray, t: float, keep: bool = True) -> np.ndarray:
        """The filtered value of ``x`` (n,) observed at time ``t`` seconds; a new array, same dtype.

        ``keep=False`` computes the same value and leaves the filter as it was (a rehearsal of the frame path).
        """
        x = np.asarray(x)
        if self._x is None or self._t is None or self._dx is None or self._x.shape != x.shape:
            if keep:
                self._x, self._dx, self._t = x.astype(np.float64), np.zeros(x.shape), t
            return x.copy()
        dt = t - self._t
        if dt <= 0:  # same or earlier timestamp (a repeated frame): nothing new to filter in
            return self._x.astype(x.dtype)
        dx = (x - self._x) / dt
        d_smooth = self._dx + smoothing_factor(dt, self.d_cutoff) * (dx - self._dx)
        cutoff = self.min_cutoff + self.beta * np.abs(d_smooth)
        smooth = self._x + smoothing_factor(dt, cutoff) * (x - self._x)
        if keep:
            self._x, self._dx, self._t = smooth, d_smooth, t
        return smooth.astype(x.dtype)
