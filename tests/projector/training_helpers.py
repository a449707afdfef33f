"""Small real training runs shared by the training tests: slices of the bundled corpus, few epochs, few samples."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from onmodel.paths import bundled_takes
from onmodel.projector.train import TrainConfig
from onmodel.takes import Take, read_takes, write_take

#: Frames kept of each bundled take: 4 blocks of 240, one held out.
SLICE_FRAMES = 900
SMALL_GRID = {"top": ((7, 4, 7),), "bottom": ((12, 7, 12),)}


def small_config(**changes) -> TrainConfig:
    """Seconds, not a minute: 4 epochs on 800 balanced samples in 8 clusters, one fit per width."""
    base = TrainConfig(epochs=4, samples=800, clusters=8, batch_size=64, grid=SMALL_GRID, restarts=1)
    return dataclasses.replace(base, **changes)


def sliced_takes(frames: int = SLICE_FRAMES) -> list[Take]:
    """The first ``frames`` frames of each bundled take (in memory, no path)."""
    return [dataclasses.replace(t, weights=t.weights[:frames], path=None, timecodes=None, extra_columns={},
                                source_values=None) for t in read_takes(bundled_takes())]


def write_slices(folder: Path, frames: int = SLICE_FRAMES) -> list[Path]:
    """The bundled takes cut to ``frames`` frames, written as real Live Link Face CSVs into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for take in read_takes(bundled_takes()):
        assert take.path is not None
        path = folder / take.path.name
        cut = dataclasses.replace(
            take, weights=take.weights[:frames], timecodes=take.timecodes[:frames] if take.timecodes else None,
            extra_columns={k: v[:frames] for k, v in take.extra_columns.items()},
            source_values=None if take.source_values is None else take.source_values[:frames])
        write_take(path, cut)
        paths.append(path)
    return paths
