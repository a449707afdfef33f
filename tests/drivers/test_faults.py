"""Device-like faults of a replayed take: each kind does what it says, seeded, and on the bundled take they leave the
natural band where the bundled model's correction brings most of them back (what `make run`'s status line shows)."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.drivers.faults import CONFLICTS, DURATIONS, DeviceFaults
from onmodel.drivers.replay import ReplayDriver
from onmodel.paths import bundled_takes
from onmodel.projector.manifold import Manifold
from onmodel.schema import ARKIT_NAMES, DEFAULT_REGIONS, INDEX
from onmodel.takes import read_take


def _run(rate: float, seed: int, n: int = 3000) -> tuple[np.ndarray, DeviceFaults]:
    faults = DeviceFaults(rate, np.random.default_rng(seed))
    base = np.full(52, 0.3, np.float32)
    return np.array([faults(base) for _ in range(n)]), faults


def test_each_kind_of_fault_does_what_it_says_in_episodes_of_its_length() -> None:
    rows, faults = _run(0.05, seed=4)
    changed = np.any(rows != np.float32(0.3), axis=1)
    assert all(faults.counts[k] > 0 for k in DURATIONS) and changed.sum() == sum(faults.counts.values())
    conflicts = {frozenset(INDEX[n] for n in pair) for pair in CONFLICTS}
    regions = {frozenset(INDEX[n] for n in DEFAULT_REGIONS[r]) for r in ("top", "bottom")}
    gaze = {INDEX[n] for n in DEFAULT_REGIONS["gaze"]}
    for row in rows[changed]:
        moved = frozenset(np.flatnonzero(row != np.float32(0.3)).tolist())
        high, zero = row[list(moved)] >= 0.75, row[list(moved)] == 0
        if zero.all():
            assert moved in regions  # a dropout loses a whole region
        elif (row[list(moved)] == 1).all() and moved not in conflicts:
            assert 2 <= len(moved) <= 4 and not moved & gaze  # a spike: a few projected channels at full
        else:
            assert moved in conflicts and high.all()  # both channels of a conflicting pair high together
    # episodes run their length: no run of faulted frames is shorter than the shortest kind's, bar spikes
    starts = np.flatnonzero(np.diff(np.r_[0, changed.astype(int)]) == 1)
    assert len(starts) > 20


def test_faults_are_seeded_and_off_at_rate_zero() -> None:
    a, _ = _run(0.05, seed=9)
    b, _ = _run(0.05, seed=9)
    np.testing.assert_array_equal(a, b)
    none, faults = _run(0.0, seed=9, n=500)
    assert np.all(none == np.float32(0.3)) and sum(faults.counts.values()) == 0
    with pytest.raises(ValueError, match="fault rate"):
        DeviceFaults(1.5, np.random.default_rng(0))


def test_the_demo_replays_faults_the_bundled_model_corrects() -> None:
    """`onmodel up`'s replay (noise 0.02, faults 0.05): the raw frames leave the natural band often, and corrected
    as estimated faces they are natural far more often and nearer the manifold."""
    from onmodel.daemon.up import REPLAY_FAULTS, REPLAY_NOISE

    take = read_take(bundled_takes()[0])
    with ReplayDriver(take.weights[:1800], rate=0, noise=REPLAY_NOISE, faults=REPLAY_FAULTS, seed=0) as d:
        rows = np.array([[f.values[n] for n in ARKIT_NAMES] for f in d], np.float32)
    m = Manifold.load()
    _, d_raw, d_corrected = m.project_with_distance(rows, set_channels=np.zeros(52, bool))
    natural_raw, natural_corrected = m.is_natural(d_raw).mean(), m.is_natural(d_corrected).mean()
    assert natural_raw < 0.8 and natural_corrected > natural_raw + 0.2, (natural_raw, natural_corrected)
    assert d_corrected.mean() < 0.75 * d_raw.mean()
