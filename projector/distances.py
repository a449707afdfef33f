"""A model's distance of faces from the manifold: per region, and in total (their L2)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class ManifoldLike(Protocol):
    """What measuring and refining need of a model (:class:`onmodel.projector.manifold.Manifold` provides it)."""

    version: str
    regions: tuple[str, ...]

    def project(self, x: Any) -> np.ndarray: ...

    def project_raw(self, x: Any) -> np.ndarray: ...

    def distance(self, x: Any) -> np.ndarray: ...


def distances(manifold: ManifoldLike, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(total (n,), per region (n, n_regions)): the projector's distance of ``faces`` (n, 52); total is their L2."""
    per = np.asarray(manifold.distance(np.asarray(faces, dtype=np.float32)), dtype=np.float32)
    per = per.reshape(len(faces), -1)
    return np.sqrt((per.astype(np.float64) ** 2).sum(axis=1)).astype(np.float32), per
