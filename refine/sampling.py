"""Neighbourhood sampling around a posed face (the paper's section "Face refinement").

Three sources of nearby faces, each following the paper's rule:

* S1 — for each *active* blendshape (``x0[i] > tau``, tau = 0.15), faces that differ from ``x0`` on that one axis only,
  uniform in ``[x0[i] - tau, x0[i] + tau]`` clipped to [0, 1];
* S2 — faces that differ on all active axes at once, each uniform in its own clipped interval;
* S3 — bookmarks within ``bookmark_radius`` (L2 over the 52 channels) of ``x0``.

The raw S1/S2 samples are mostly off the manifold; their projections are on it. The neighbourhood keeps both (and
``x0`` with its own projection) so that the 2D embedding reaches on and off the manifold. Everything is seeded.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from onmodel.schema import DEFAULT_REGIONS, INDEX, N_CHANNELS, PASSTHROUGH_REGIONS, check_face

log = logging.getLogger(__name__)

#: Activation threshold and half-width of the S1/S2 intervals (paper: 0.15).
TAU = 0.15
#: Default S3 radius: L2 distance over the 52 channels. About what S2 moves a face with five active channels.
BOOKMARK_RADIUS = 0.5
#: Default number of faces in a neighbourhood (x0, raw samples, projections, bookmarks together).
DEFAULT_SIZE = 30
#: The smallest neighbourhood worth fitting: x0, its projection, and two raw samples with their projections.
MIN_SIZE = 6

#: Channels sampled by default: every channel of a projected region (gaze passes through the manifold unchanged,
#: so moving it would add spread to the embedding that the distance map cannot show).
DEFAULT_CHANNELS: np.ndarray = np.array(sorted(
    INDEX[n] for region, names in DEFAULT_REGIONS.items() if region not in PASSTHROUGH_REGIONS for n in names))

#: ``project(faces (n, 52)) -> (n, 52)``: the manifold projection.
ProjectFn = Callable[[np.ndarray], np.ndarray]


class Kind(IntEnum):
    """Where a face of the neighbourhood comes from."""

    X0 = 0
    S1 = 1
    S2 = 2
    S3 = 3


@dataclass(frozen=True)
class Neighbourhood:
    """The faces around ``x0``; row 0 of ``faces`` is ``x0`` itself.

    ``faces`` (n, 52) float32; ``kind`` (n,) :class:`Kind` values; ``projected`` (n,) bool, true where the row is the
    manifold projection of row ``origin[j]`` (raw rows have ``origin[j] == j``); ``axis`` (n,) the S1 axis of the row
    (of its raw origin for a projection), -1 elsewhere; ``active`` the active channel indices, most active first.
    ``fallback`` is true when ``x0`` had no active channel and every sampled channel was treated as active.
    """

    x0: np.ndarray
    faces: np.ndarray
    kind: np.ndarray
    projected: np.ndarray
    origin: np.ndarray
    axis: np.ndarray
    active: np.ndarray
    tau: float
    fallback: bool

    def __len__(self) -> int:
        return int(self.faces.shape[0])

    @property
    def raw(self) -> np.ndarray:
        """(n,) bool: rows that are not projections."""
        return ~self.projected


def active_channels(x0: np.ndarray, tau: float = TAU, channels: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``channels`` (default :data:`DEFAULT_CHANNELS`) with ``x0 > tau``, most active first."""
    chans = DEFAULT_CHANNELS if channels is None else np.asarray(channels, dtype=np.intp)
    act = chans[x0[chans] > tau]
    return act[np.argsort(-x0[act], kind="stable")]


def intervals(x0: np.ndarray, axes: np.ndarray, tau: float = TAU) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), each (len(axes),): ``[x0 - tau, x0 + tau]`` clipped to [0, 1] on ``axes``."""
    v = x0[axes].astype(np.float64)
    return np.clip(v - tau, 0.0, 1.0), np.clip(v + tau, 0.0, 1.0)


def sample_s1(x0: np.ndarray, axes: np.ndarray, n: int, rng: np.random.Generator,
              tau: float = TAU) -> tuple[np.ndarray, np.ndarray]:
    """S1: ``n`` faces (n, 52), each ``x0`` moved along one of ``axes``; and that axis per face (n,).

    Faces are dealt to the axes in turn (``axes`` order: most active first), so every axis gets ``n // len(axes)`` or
    one more.
    """
    if n <= 0 or len(axes) == 0:
        return np.empty((0, N_CHANNELS), np.float32), np.empty(0, np.intp)
    which = np.asarray(axes, dtype=np.intp)[np.arange(n) % len(axes)]
    lo, hi = intervals(x0, which, tau)
    faces = np.repeat(x0[None, :].astype(np.float32), n, axis=0)
    faces[np.arange(n), which] = rng.uniform(lo, hi)
    return faces, which


def sample_s2(x0: np.ndarray, axes: np.ndarray, n: int, rng: np.random.Generator, tau: float = TAU) -> np.ndarray:
    """S2: ``n`` faces (n, 52), ``x0`` with every one of ``axes`` drawn uniform in its clipped interval."""
    if n <= 0 or len(axes) == 0:
        return np.empty((0, N_CHANNELS), np.float32)
    lo, hi = intervals(x0, axes, tau)
    faces = np.repeat(x0[None, :].astype(np.float32), n, axis=0)
    faces[:, axes] = rng.uniform(lo, hi, size=(n, len(axes)))
    return faces


def select_bookmarks(x0: np.ndarray, bookmarks: np.ndarray | None, radius: float = BOOKMARK_RADIUS,
                     limit: int | None = None) -> np.ndarray:
    """S3: the bookmarks (m, 52) within L2 ``radius`` of ``x0``, nearest first, at most ``limit``; (k, 52)."""
    if bookmarks is None or len(bookmarks) == 0:
        return np.empty((0, N_CHANNELS), np.float32)
    marks = np.asarray(bookmarks, dtype=np.float32).reshape(-1, N_CHANNELS)
    dist = np.linalg.norm(marks - x0[None, :], axis=1)
    near = np.flatnonzero(dist <= radius)
    near = near[np.argsort(dist[near], kind="stable")]
    return marks[near[:limit] if limit is not None else near]


def sample_neighbourhood(x0: np.ndarray, project: ProjectFn | None, *, size: int = DEFAULT_SIZE,
                         bookmarks: np.ndarray | None = None, tau: float = TAU,
                         bookmark_radius: float = BOOKMARK_RADIUS, channels: np.ndarray | None = None,
                         seed: int = 0) -> Neighbourhood:
    """About ``size`` faces around ``x0`` (52,): x0, S1 and S2 raw samples, their projections, S3 bookmarks.

    Bookmarks take at most a quarter of the faces; the rest is x0 and raw samples, each with its projection when
    ``project`` is given; the raw samples are split evenly between S1 and S2. ``channels`` limits which channels are
    sampled (default: the projected regions' channels). ``x0`` with no active channel is a neutral-ish face: then
    every sampled channel counts as active, so the neighbourhood reaches out in all directions from it.
    """
    if size < MIN_SIZE:
        raise ValueError(f"a neighbourhood needs at least {MIN_SIZE} faces, got size={size}")
    x0 = check_face(x0, "x0")
    rng = np.random.default_rng(seed)
    active = active_channels(x0, tau, channels)
    fallback = active.size == 0
    if fallback:
        active = DEFAULT_CHANNELS if channels is None else np.asarray(channels, dtype=np.intp)
        log.info("x0 has no channel above tau=%.2f: sampling all %d channels", tau, active.size)

    s3 = select_bookmarks(x0, bookmarks, bookmark_radius, limit=size // 4)
    per_raw = 2 if project is not None else 1  # a raw face and its projection
    n_raw = max(2, (size - len(s3)) // per_raw - 1)  # minus x0's own row(s)
    n_s1 = (n_raw + 1) // 2
    s1, s1_axes = sample_s1(x0, active, n_s1, rng, tau)
    s2 = sample_s2(x0, active, n_raw - n_s1, rng, tau)

    raw = np.concatenate([x0[None, :], s1, s2])
    kinds = np.concatenate([[Kind.X0], np.full(len(s1), Kind.S1), np.full(len(s2), Kind.S2)]).astype(np.int8)
    axes = np.concatenate([[-1], s1_axes, np.full(len(s2), -1)]).astype(np.intp)
    projected = None if project is None else np.asarray(project(raw), dtype=np.float32).reshape(len(raw),
                                                                                               N_CHANNELS)
    return _assemble(x0, raw, kinds, axes, projected, s3, active, tau, fallback)


def _assemble(x0: np.ndarray, raw: np.ndarray, kinds: np.ndarray, axes: np.ndarray, projected: np.ndarray | None,
              s3: np.ndarray, active: np.ndarray, tau: float, fallback: bool) -> Neighbourhood:
    """The neighbourhood's rows in order: the raw faces (x0 first), their projections (if any), the bookmarks."""
    n = len(raw)
    blocks = [(raw, kinds, axes, np.arange(n), False)]
    if projected is not None:
        blocks.append((projected, kinds, axes, np.arange(n), True))
    start = n * len(blocks)
    blocks.append((s3, np.full(len(s3), Kind.S3, np.int8), np.full(len(s3), -1, np.intp),
                   start + np.arange(len(s3)), False))
    return Neighbourhood(
        x0=x0, faces=np.clip(np.concatenate([b[0] for b in blocks]), 0.0, 1.0).astype(np.float32),
        kind=np.concatenate([b[1] for b in blocks]),
        projected=np.concatenate([np.full(len(b[0]), b[4]) for b in blocks]),
        origin=np.concatenate([b[3] for b in blocks]), axis=np.concatenate([b[2] for b in blocks]),
        active=active, tau=tau, fallback=fallback)
