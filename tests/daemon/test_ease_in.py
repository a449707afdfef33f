"""A source back after it was eased out ramps in from neutral (merge.ease_in_s); a new one appears at once."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.daemon.config import DaemonConfig, MergeConfig
from onmodel.daemon.merge import Merger
from onmodel.errors import ConfigError
from onmodel.schema import ALL_CHANNELS_MASK, N_CHANNELS

S = 10**9
FACE = np.full(N_CHANNELS, 0.8, np.float32)


def _gone(merger: Merger, name: str, t: int) -> int:
    """``name`` speaks at ``t``, then stays silent until it is eased out and forgotten; the time after that."""
    merger.update(name, FACE, ALL_CHANNELS_MASK, 0, t)
    t_out = t + int(1.2 * S)  # stale after 0.5 s, eased out 0.5 s later
    merger.merged(t_out)
    assert name not in merger
    return t_out


def test_a_forgotten_source_ramps_back_in_and_a_new_one_appears_at_once() -> None:
    merger = Merger(MergeConfig(stale_timeout_s=0.5, ease_s=0.5, ease_in_s=0.5))
    t = _gone(merger, "alice", 0)
    got = []
    for i, f in enumerate((0.0, 0.25, 0.5, 0.75)):  # back, and sending while it ramps in
        merger.update("alice", FACE, ALL_CHANNELS_MASK, i + 1, t + int(f * S))
        got.append(float(merger.merged(t + int(f * S))[0][0]))
    assert got[0] == 0.0 and got[1] == pytest.approx(0.4) and got[2:] == [pytest.approx(0.8)] * 2
    merger.update("bob", FACE, ALL_CHANNELS_MASK, 0, t)  # never seen before: at once
    assert float(merger.merged(t)[0][0]) == pytest.approx(0.8)


def test_without_ease_in_a_returning_source_is_back_at_once() -> None:
    merger = Merger(MergeConfig(stale_timeout_s=0.5, ease_s=0.5))
    t = _gone(merger, "alice", 0)
    merger.update("alice", FACE, ALL_CHANNELS_MASK, 1, t)
    assert float(merger.merged(t)[0][0]) == pytest.approx(0.8)


def test_ease_in_is_checked() -> None:
    config = DaemonConfig()
    config.merge.ease_in_s = -1.0
    with pytest.raises(ConfigError, match="merge.ease_in_s"):
        config.validate()
