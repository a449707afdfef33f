"""Small model bundles built from known weights, and long takes, shared by the projector (and studio) tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from onmodel.paths import bundled_takes
from onmodel.projector.bundle import RegionSpec, save_bundle
from onmodel.schema import DEFAULT_REGIONS


def random_weights(specs: list[RegionSpec], seed: int = 0, scale: float = 1.0
                   ) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """He-style random weights for ``specs``: outputs spread over (0, 1) rather than all near 0.5."""
    rng = np.random.default_rng(seed)
    out = {}
    for spec in specs:
        layers = []
        for layer in spec.layers():
            w = rng.normal(0, scale * np.sqrt(2 / layer["in"]), size=(layer["in"], layer["out"]))
            b = rng.normal(0, 0.3, size=layer["out"])
            layers.append((w.astype(np.float32), b.astype(np.float32)))
        out[spec.name] = layers
    return out


def default_specs(top: tuple[int, ...] = (7, 4, 7), bottom: tuple[int, ...] = (12, 7, 12)) -> list[RegionSpec]:
    return [RegionSpec("top", DEFAULT_REGIONS["top"], top), RegionSpec("bottom", DEFAULT_REGIONS["bottom"], bottom)]


def write_bundle(path: Path, specs: list[RegionSpec] | None = None, seed: int = 0) -> Path:
    specs = specs or default_specs()
    return save_bundle(path, specs, random_weights(specs, seed), DEFAULT_REGIONS["gaze"],
                       corpus=[{"file": "synthetic", "sha256": "0" * 64, "frames": 0}],
                       training={"seed": seed, "note": "random weights for tests"}, metrics={})


def long_take(path: Path, target_bytes: int) -> Path:
    """A Live Link Face take of about ``target_bytes``: the bundled ROM take's rows over and over."""
    header, *body = bundled_takes()[0].read_text().splitlines(keepends=True)
    with path.open("w") as fh:
        fh.write(header)
        size = len(header)
        while size < target_bytes:
            for line in body:
                fh.write(line)
                size += len(line)
    return path
