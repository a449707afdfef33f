"""Small model bundles for the daemon tests: real bundles written by projector.bundle, with seeded random weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from onmodel.projector.bundle import RegionSpec, save_bundle
from onmodel.schema import DEFAULT_REGIONS

HIDDEN = {"top": (7, 4, 7), "bottom": (12, 7, 12)}


def make_bundle(path: Path, seed: int) -> Path:
    """A two-region bundle (top 7-4-7, bottom 12-7-12, gaze passed through) with weights drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    specs, weights = [], {}
    for name, hidden in HIDDEN.items():
        channels = DEFAULT_REGIONS[name]
        specs.append(RegionSpec(name=name, channels=channels, hidden=hidden))
        sizes = (len(channels), *hidden, len(channels))
        weights[name] = [(rng.normal(0, 0.5, (a, b)), rng.normal(0, 0.1, b)) for a, b in zip(sizes, sizes[1:])]
    return save_bundle(path, specs, weights, passthrough=DEFAULT_REGIONS["gaze"], corpus=[],
                       training={"seed": seed}, metrics={})
