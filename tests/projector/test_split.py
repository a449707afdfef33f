"""The train/validation split: contiguous time blocks, a guard around them, never neighbouring frames across."""

import numpy as np
import pytest

from onmodel.errors import ConfigError
from onmodel.projector.split import Block, SplitConfig, holdout_blocks, masks, split_frames


def test_blocks_are_contiguous_spread_and_about_a_fifth():
    cfg = SplitConfig()
    blocks = holdout_blocks([4030, 3809], ["a.csv", "b.csv"], cfg)
    for t, n in enumerate((4030, 3809)):
        mine = [b for b in blocks if b.take == t]
        assert len(mine) >= 2
        held = sum(b.stop - b.start for b in mine)
        assert 0.15 < held / n < 0.25
        starts = [b.start for b in mine]
        assert starts[0] > 0 and starts[-1] + cfg.block_frames < n  # neither end of the take only
        assert all(b.start % cfg.block_frames == 0 for b in mine)


@pytest.mark.parametrize("guard", [0, 15, 40])
def test_no_training_frame_neighbours_a_validation_frame(guard):
    n = 2000
    blocks = holdout_blocks([n], ["a.csv"], SplitConfig(block_frames=240, guard_frames=guard))
    train, val = masks(n, blocks, guard)
    ti, vi = np.flatnonzero(train), np.flatnonzero(val)
    assert not (train & val).any()
    assert np.abs(ti[:, None] - vi[None, :]).min() > guard
    assert train.sum() == n - sum(b.stop - b.start for b in blocks) - 2 * guard * len(blocks)


def test_split_frames_keeps_takes_apart():
    a = np.arange(1000, dtype=np.float32)[:, None].repeat(52, 1)
    b = -np.arange(600, dtype=np.float32)[:, None].repeat(52, 1)
    blocks = [Block(0, "a", 480, 720), Block(1, "b", 240, 480)]
    train, val = split_frames([a, b], blocks, 10)
    assert val.shape == (480, 52) and np.array_equal(val[:240, 0], np.arange(480, 720))
    assert np.array_equal(val[240:, 0], -np.arange(240, 480))
    assert len(train) == (1000 - 240 - 20) + (600 - 240 - 20)


def test_block_json_round_trip():
    b = Block(1, "x.csv", 240, 480)
    assert Block.from_json(b.to_json()) == b


def test_too_short_corpus_is_a_clear_error():
    with pytest.raises(ConfigError, match="too short"):
        holdout_blocks([100], ["a.csv"], SplitConfig())
