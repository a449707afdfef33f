"""The One Euro filter against a scalar transcription of the paper's algorithm, and its behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onmodel.daemon.smoothing import OneEuroFilter


def reference(xs: list[float], ts: list[float], min_cutoff: float, beta: float, d_cutoff: float) -> list[float]:
    """Casiez et al. 2012, the pseudo-code of the paper, one scalar at a time."""

    def alpha(rate: float, cutoff: float) -> float:
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau * rate)

    out, x_prev, dx_prev, t_prev = [], None, 0.0, None
    for x, t in zip(xs, ts, strict=True):
        if x_prev is None:
            x_prev, t_prev = x, t
            out.append(x)
            continue
        rate = 1.0 / (t - t_prev)
        dx = (x - x_prev) * rate
        dx_hat = dx_prev + alpha(rate, d_cutoff) * (dx - dx_prev)
        cutoff = min_cutoff + beta * abs(dx_hat)
        x_hat = x_prev + alpha(rate, cutoff) * (x - x_prev)
        x_prev, dx_prev, t_prev = x_hat, dx_hat, t
        out.append(x_hat)
    return out


def test_matches_the_scalar_reference_per_channel() -> None:
    rng = np.random.default_rng(0)
    ts = np.cumsum(rng.uniform(0.005, 0.03, 200))  # irregular sampling
    xs = np.clip(np.sin(ts[:, None] * [1.0, 7.0, 20.0]) * 0.5 + 0.5 + rng.normal(0, 0.05, (200, 3)), 0, 1)
    f = OneEuroFilter(min_cutoff=1.5, beta=0.3, d_cutoff=1.0)
    got = np.array([f(x.astype(np.float32), t) for x, t in zip(xs, ts, strict=True)])
    for c in range(3):
        np.testing.assert_allclose(got[:, c], reference(list(xs[:, c]), list(ts), 1.5, 0.3, 1.0), atol=1e-6)


def test_jitter_is_reduced_and_a_fast_move_followed() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(600) / 60.0
    still = 0.3 + rng.normal(0, 0.03, 600)
    f = OneEuroFilter(min_cutoff=1.0, beta=0.1)
    smoothed = np.array([f(np.array([v]), ti)[0] for v, ti in zip(still, t, strict=True)])
    assert smoothed[60:].std() < still[60:].std() / 3
    step = np.where(t < 5, 0.0, 1.0)
    slow, fast = OneEuroFilter(1.0, 0.0), OneEuroFilter(1.0, 5.0)
    lag = [np.argmax(np.array([flt(np.array([v]), ti)[0] for v, ti in zip(step, t, strict=True)]) > 0.9)
           for flt in (slow, fast)]
    assert lag[1] < lag[0]  # beta raises the cutoff with speed: less lag on fast moves


def test_repeated_timestamp_returns_the_last_value_and_bad_parameters_are_refused() -> None:
    f = OneEuroFilter()
    f(np.array([0.0]), 0.0)
    a = f(np.array([1.0]), 0.1)
    np.testing.assert_array_equal(f(np.array([0.5]), 0.1), a)
    with pytest.raises(ValueError):
        OneEuroFilter(min_cutoff=0)
