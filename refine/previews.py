"""Previews in five directions from the current point of an embedding, labelled with the muscles that change most.

From a latent point p, five rays leave at 72° apart (the first straight up the map); each preview is the farthest point
along its ray that is still inside the map *and* where the embedding has data (GP confidence at least
:data:`~onmodel.refine.embedding.MIN_CONFIDENCE`: farther out every decoded face is the neighbourhood's mean face, so
previews there would all look alike), the face decoded there, and the blendshapes whose weights change most between p
and that face, ranked, with signed amounts (the paper's users asked for more than the top one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from onmodel.refine.embedding import MIN_CONFIDENCE, Embedding
from onmodel.schema import ARKIT_NAMES

N_DIRECTIONS = 5
#: How many changed muscles a preview lists at most.
TOP_CHANGES = 5
#: Changes smaller than this are not worth naming.
MIN_CHANGE = 0.01
#: Points tried along each ray.
RAY_STEPS = 64


@dataclass(frozen=True)
class Change:
    """One blendshape's change: ``delta`` = weight at the preview − weight at the current point."""

    name: str
    index: int
    delta: float


@dataclass(frozen=True)
class Preview:
    """The face at the far end of one direction. ``angle`` in degrees (0 = +u, counter-clockwise)."""

    angle: float
    point: np.ndarray
    weights: np.ndarray
    distance: float
    changes: tuple[Change, ...]

    def label(self, top: int = 3) -> str:
        """E.g. ``"jawOpen +0.31, mouthFunnel -0.12"``; ``"no change"`` when nothing moves."""
        return ", ".join(f"{c.name} {c.delta:+.2f}" for c in self.changes[:top]) or "no change"


def ray_to_edge(start: np.ndarray, direction: np.ndarray, extent: tuple[float, float, float, float]) -> np.ndarray:
    """The farthest point (2,) from ``start`` (inside the rectangle ``extent``) along ``direction`` within it."""
    u0, u1, v0, v1 = extent
    lo, hi = np.array([u0, v0]), np.array([u1, v1])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(direction > 0, (hi - start) / direction, np.inf)
        t_lo = np.where(direction < 0, (lo - start) / direction, np.inf)
    t = float(min(t_hi.min(), t_lo.min()))
    return np.clip(start + t * direction, lo, hi)


def ranked_changes(before: np.ndarray, after: np.ndarray, top: int = TOP_CHANGES,
                   min_change: float = MIN_CHANGE) -> tuple[Change, ...]:
    """The ``top`` largest changes from face ``before`` (52,) to ``after`` (52,), largest first, all ≥ min_change."""
    delta = np.asarray(after, dtype=np.float64) - np.asarray(before, dtype=np.float64)
    order = np.argsort(-np.abs(delta), kind="stable")[:top]
    return tuple(Change(ARKIT_NAMES[i], int(i), float(delta[i])) for i in order if abs(delta[i]) >= min_change)


def previews(embedding: Embedding, point: Any = None, n: int = N_DIRECTIONS,
             top: int = TOP_CHANGES) -> list[Preview]:
    """``n`` previews from latent ``point`` (2,) (default: x0's point); a point outside the map is clamped into it."""
    u0, u1, v0, v1 = embedding.extent
    p = embedding.x0_point if point is None else np.asarray(point, dtype=np.float64).reshape(2)
    if not np.all(np.isfinite(p)):
        raise ValueError("latent point must be finite")
    p = np.clip(p, [u0, v0], [u1, v1])
    angles = 90.0 + 360.0 / n * np.arange(n)
    dirs = np.column_stack([np.cos(np.radians(angles)), np.sin(np.radians(angles))])
    ends = np.array([_farthest_supported(embedding, p, ray_to_edge(p, d, embedding.extent)) for d in dirs])
    faces = embedding.decode(np.vstack([p[None, :], ends]))
    dist = embedding.map_at(ends)
    return [Preview(angle=float(a % 360.0), point=e, weights=f, distance=float(d),
                    changes=ranked_changes(faces[0], f, top))
            for a, e, f, d in zip(angles, ends, faces[1:], dist, strict=True)]


def _farthest_supported(embedding: Embedding, start: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """The farthest point (2,) on the segment start→edge with confidence ≥ MIN_CONFIDENCE (the edge if none is)."""
    steps = np.linspace(0.0, 1.0, RAY_STEPS + 1)[:, None]
    line = start[None, :] + steps * (edge - start)[None, :]
    ok = np.flatnonzero(embedding.confidence(line) >= MIN_CONFIDENCE)
    return line[ok[-1]] if ok.size and ok[-1] > 0 else edge
