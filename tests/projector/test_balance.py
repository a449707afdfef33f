"""Balancing: exact sample counts, every cluster represented equally, SMOTE within clusters, seeded, bookmarks."""

import numpy as np
import pytest

from onmodel.paths import bundled_takes
from onmodel.projector.balance import balance, cluster, even_targets
from onmodel.schema import DEFAULT_REGIONS, INDEX
from onmodel.takes import read_take

TOP = [INDEX[n] for n in DEFAULT_REGIONS["top"]]


@pytest.fixture(scope="module")
def frames():
    """1,200 real frames of the top region: a resting stretch and a few expressions, far from balanced."""
    return read_take(bundled_takes()[0]).weights[:1200, TOP]


def test_even_targets_sum_and_spread():
    t = even_targets(10_000, 32)
    assert t.sum() == 10_000 and t.max() - t.min() <= 1


def test_balances_to_the_requested_count_with_every_cluster_represented(frames):
    labels = cluster(frames, 12, seed=0)
    sizes = np.bincount(labels)
    assert sizes.max() > 4 * sizes.min(), "the real slice should be imbalanced for this test to mean anything"
    b = balance(frames, n_samples=1000, n_clusters=12, seed=0)
    assert b.x.shape == (1000, len(TOP)) and b.x.dtype == np.float32
    assert b.n_clusters == 12 and b.cluster_sizes.sum() == len(frames)
    counts = np.bincount(b.labels, minlength=12)
    assert counts.sum() == 1000 and counts.min() >= 83 and counts.max() <= 84
    assert b.x.min() >= 0.0 and b.x.max() <= 1.0


def test_smote_samples_stay_inside_their_cluster(frames):
    b = balance(frames, n_samples=1000, n_clusters=12, seed=0)
    labels = cluster(frames, 12, seed=0)
    for c in range(12):
        own = frames[labels == c]
        made = b.x[b.labels == c]
        # SMOTE interpolates between neighbours of one cluster: new samples lie in the cluster's bounding box
        assert np.all(made >= own.min(0) - 1e-6) and np.all(made <= own.max(0) + 1e-6)


def test_large_clusters_are_undersampled_to_real_frames(frames):
    labels = cluster(frames, 12, seed=0)
    big = int(np.argmax(np.bincount(labels)))
    b = balance(frames, n_samples=1000, n_clusters=12, seed=0)
    kept = b.x[b.labels == big]
    originals = {row.tobytes() for row in frames[labels == big]}
    assert all(row.tobytes() in originals for row in kept)  # undersampling keeps real frames, makes none up


def test_seeded_and_reproducible(frames):
    a = balance(frames, n_samples=600, n_clusters=8, seed=3)
    b = balance(frames, n_samples=600, n_clusters=8, seed=3)
    c = balance(frames, n_samples=600, n_clusters=8, seed=4)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.labels, b.labels)
    assert not np.array_equal(a.x, c.x)


def test_extra_faces_get_their_share_evenly(frames):
    extra = np.full((3, len(TOP)), 0.9, dtype=np.float32) * np.arange(1, 4, dtype=np.float32)[:, None] / 3
    b = balance(frames, n_samples=1000, n_clusters=8, seed=0, extra=extra, extra_share=0.1)
    assert len(b.x) == 1000
    rows = b.x[b.labels == 8]
    assert len(rows) == 100
    counts = [int(np.all(rows == e, axis=1).sum()) for e in extra]
    assert sorted(counts) == [33, 33, 34]


def test_tiny_clusters_and_few_distinct_frames():
    x = np.array([[0.0, 0.0]] * 20 + [[1.0, 1.0]] + [[0.5, 0.2]] * 2, dtype=np.float32)
    b = balance(x, n_samples=30, n_clusters=5, seed=0)  # 3 distinct frames: 3 clusters, one of a single frame
    assert len(b.x) == 30 and b.n_clusters == 3
    assert sorted(np.bincount(b.labels).tolist()) == [10, 10, 10]


def test_rejects_bad_input():
    with pytest.raises(ValueError):
        balance(np.zeros((1, 3)), n_samples=10)
    with pytest.raises(ValueError):
        balance(np.random.default_rng(0).random((20, 3)), n_samples=10, extra_share=1.5)
