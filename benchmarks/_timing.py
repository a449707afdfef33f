"""Timing shared by the viewer benchmarks (rig_eval.py, render_fps.py)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def best_median_ms(fn: Callable[[Any], object], inputs: Sequence[Any], repeats: int = 3, warmup: int = 5) -> float:
    """The best of ``repeats`` medians of ``fn(x)`` over ``inputs``, in ms: the machine is shared, so the least
    disturbed pass is the closest to the code's own cost."""
    for x in inputs[:warmup]:
        fn(x)
    best = np.inf
    for _ in range(repeats):
        times = []
        for x in inputs:
            t0 = time.perf_counter()
            fn(x)
            times.append(time.perf_counter() - t0)
        best = min(best, float(np.median(times)))
    return best * 1000
