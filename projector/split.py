"""Train/validation split by contiguous time blocks, never by random frames.

Neighbouring frames at 30 fps are near-duplicates: a random split would put the twin of every validation frame in the
training set and measure memory, not generalisation. Each take is cut into blocks of ``block_frames``; about one block
in ``holdout_every`` is held out, spread evenly along the take, and the training frames within ``guard_frames`` of a
held-out block are dropped from both sides so no validation frame has a training neighbour closer than the guard.
numpy only: evaluation reads the held-out blocks back from a model's manifest.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from onmodel.errors import ConfigError


@dataclass(frozen=True)
class SplitConfig:
    block_frames: int = 240  # 8 s at 30 fps: several expressions of a range-of-motion take
    holdout_every: int = 5  # ~20 % of the frames held out
    guard_frames: int = 15  # 0.5 s of training frames dropped around each held-out block


@dataclass(frozen=True)
class Block:
    """Frames ``start:stop`` of take number ``take`` (its file name ``file``) are held out."""

    take: int
    file: str
    start: int
    stop: int

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Block:
        return cls(take=int(data["take"]), file=str(data["file"]), start=int(data["start"]), stop=int(data["stop"]))


def holdout_blocks(lengths: Sequence[int], names: Sequence[str], config: SplitConfig) -> list[Block]:
    """The held-out blocks of takes with ``lengths`` frames each; a take shorter than two blocks gives none."""
    if config.block_frames < 1 or config.holdout_every < 2 or config.guard_frames < 0:
        raise ConfigError(f"invalid split settings {config}")
    blocks = []
    for t, (n, name) in enumerate(zip(lengths, names, strict=True)):
        n_blocks = -(-n // config.block_frames)
        if n_blocks < 2:
            continue
        n_hold = max(1, round(n_blocks / config.holdout_every))
        for i in range(n_hold):
            k = int((i + 0.5) * n_blocks / n_hold)
            blocks.append(Block(t, name, k * config.block_frames, min((k + 1) * config.block_frames, n)))
    if not blocks:
        raise ConfigError(f"corpus too short to hold out a block of {config.block_frames} frames for validation "
                          f"(take lengths {list(lengths)})")
    return blocks


def masks(n_frames: int, blocks: Sequence[Block], guard: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) boolean masks (n_frames,) of one take, given its held-out ``blocks``."""
    val = np.zeros(n_frames, dtype=bool)
    near = np.zeros(n_frames, dtype=bool)
    for b in blocks:
        val[b.start:b.stop] = True
        near[max(0, b.start - guard):b.stop + guard] = True
    return ~near, val


def split_frames(frames: Sequence[np.ndarray], blocks: Sequence[Block], guard: int) -> tuple[np.ndarray, np.ndarray]:
    """Training and validation frames ((n, 52), (m, 52)) of takes ``frames`` [(n_t, 52)] for held-out ``blocks``."""
    train, val = [], []
    for t, x in enumerate(frames):
        tm, vm = masks(len(x), [b for b in blocks if b.take == t], guard)
        train.append(x[tm])
        val.append(x[vm])
    return np.concatenate(train), np.concatenate(val)
