"""Clean up a whole take: every frame projected onto the manifold, with pins that may hold over some frames only.

One code path for ``onmodel project`` and the studio's take timeline, so the two cannot drift: the same pins give
the same frames, digit for digit. The take is cut where a ranged pin starts or ends; the pieces that share a set of
pins are projected together by one :meth:`~onmodel.projector.manifold.Manifold.project_with_distance` call on all
their frames at once (a take of tens of thousands of frames costs milliseconds).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from onmodel.pins import Pin, check_frames
from onmodel.projector.manifold import Manifold
from onmodel.schema import INDEX, N_CHANNELS


def pins_by_frames(pins: Sequence[Pin], n_frames: int) -> list[tuple[dict[str, float], np.ndarray]]:
    """The take's frames grouped by the pins that hold in them: [(pins {name: value}, frame indices)], every frame
    in exactly one group. Pins over every frame come first; where pins of one channel overlap, the later holds."""
    check_frames(pins, n_frames)
    cuts = {0, n_frames}
    for pin in pins:
        if pin.frames is not None:
            cuts.update((pin.frames[0], pin.frames[1] + 1))
    edges = sorted(cuts)
    ordered = [p for p in pins if p.frames is None] + [p for p in pins if p.frames is not None]
    groups: dict[tuple[tuple[str, float], ...], list[np.ndarray]] = {}
    for start, stop in zip(edges, edges[1:], strict=False):  # within a piece no pin starts or ends
        held = {p.name: p.value for p in ordered if p.covers(start, stop - 1)}
        groups.setdefault(tuple(sorted(held.items())), []).append(np.arange(start, stop))
    return [(dict(key), np.concatenate(parts)) for key, parts in groups.items()]


def project_take(manifold: Manifold, weights: np.ndarray, pins: Sequence[Pin] = (), mode: str = "project",
                 alpha: float = 0.5, set_channels: Sequence[str] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(corrected (n, 52) float32, distance of ``weights`` (n, n_regions), distance of corrected) of a take's
    ``weights`` (n, 52), each frame under the pins that hold in it (ConfigError for a pin past the take's end).

    ``set_channels``: the channels a person set (they hold; the rest is denoised), pinned ones joining them where
    their pins hold; None: the projection guesses from how sparse each frame is."""
    weights = np.asarray(weights, np.float32)
    if weights.ndim != 2 or weights.shape[1] != N_CHANNELS:
        raise ValueError(f"weights must be (n_frames, {N_CHANNELS}), got {weights.shape}")
    n, n_regions = len(weights), len(manifold.regions)
    corrected = np.empty_like(weights)
    before = np.empty((n, n_regions), np.float32)
    after = np.empty((n, n_regions), np.float32)
    for held, frames in pins_by_frames(pins, n):
        rows = weights if len(frames) == n else weights[frames]  # one group: the whole take, as it was read
        c, b, a = manifold.project_with_distance(rows, mode, alpha, held or None,
                                                 set_channels=_set_mask(set_channels, held))
        corrected[frames], before[frames], after[frames] = c, b, a
    return corrected, before, after


def _set_mask(set_channels: Sequence[str] | None, pinned: dict[str, float]) -> np.ndarray | None:
    """(52,) bool of the set channels and the pinned ones, or None when no channel is said to be set."""
    if set_channels is None:
        return None
    mask = np.zeros(N_CHANNELS, bool)
    mask[[INDEX[name] for name in (*set_channels, *pinned)]] = True
    return mask
