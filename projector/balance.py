"""Per-region corpus balancing (paper, section Manifold learning): k-means clusters, then SMOTE oversampling of the
small clusters and random undersampling of the large ones, to a fixed sample count.

A capture corpus is dominated by the neutral face and by whatever the performer held longest; an autoencoder trained
on it as is learns the neutral face well and the rare expressions badly. Balancing gives every cluster of similar
faces the same share of the training set.

Cluster count (``DEFAULT_CLUSTERS = 32``): on the bundled corpus the silhouette score is flat (0.32-0.36 for both
regions at k = 8 ... 64), so k is a balancing granularity, not a structure found in the data. At k = 32 each cluster
gets ~312 of the 10,000 samples; the largest cluster (the resting face, ~1,400 frames) is cut about fivefold, and the
smallest still holds ~40 frames (over a second of motion), so SMOTE's 5 nearest neighbours lie within one expression
and its interpolations stay natural. Much larger k makes clusters of a few frames, where SMOTE only repeats them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

DEFAULT_CLUSTERS = 32
DEFAULT_SAMPLES = 10_000
#: SMOTE's neighbour count where clusters allow it (imbalanced-learn's default).
SMOTE_NEIGHBOURS = 5


@dataclass(frozen=True)
class Balanced:
    """A balanced sample set. ``x``: (n_samples, d) float32 in [0, 1]; ``labels``: (n_samples,) the k-means cluster of
    each sample (extra samples get label ``n_clusters``); ``cluster_sizes``: (n_clusters,) frames per cluster before
    balancing."""

    x: np.ndarray
    labels: np.ndarray
    cluster_sizes: np.ndarray

    @property
    def n_clusters(self) -> int:
        return len(self.cluster_sizes)


def even_targets(n_samples: int, n_groups: int) -> np.ndarray:
    """(n_groups,) int sample counts summing to ``n_samples``, as equal as integers allow."""
    targets = np.full(n_groups, n_samples // n_groups, dtype=np.int64)
    targets[: n_samples % n_groups] += 1
    return targets


def cluster(x: np.ndarray, n_clusters: int, seed: int) -> np.ndarray:
    """k-means labels (n,) of ``x`` (n, d); ``n_clusters`` is capped at the number of distinct frames."""
    from sklearn.cluster import KMeans

    n_distinct = len(np.unique(x, axis=0))
    k = min(n_clusters, n_distinct)
    if k < n_clusters:
        log.info("only %d distinct frames: %d clusters instead of %d", n_distinct, k, n_clusters)
    return KMeans(n_clusters=k, n_init=4, random_state=seed).fit_predict(x)


def resample_clusters(x: np.ndarray, labels: np.ndarray, targets: np.ndarray,
                      seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Undersample clusters above their target at random and oversample those below it with SMOTE.

    ``x`` (n, d), ``labels`` (n,) in 0..k-1, ``targets`` (k,) -> (x', labels') with exactly ``targets[c]`` rows of
    each cluster c. Single-frame clusters cannot be interpolated and are repeated instead.
    """
    from imblearn.over_sampling import SMOTE, RandomOverSampler
    from imblearn.under_sampling import RandomUnderSampler

    counts = np.bincount(labels, minlength=len(targets))
    under = {c: int(targets[c]) for c in range(len(targets)) if counts[c] > targets[c]}
    if under:
        x, labels = RandomUnderSampler(sampling_strategy=under, random_state=seed).fit_resample(x, labels)
    singles = {c: int(targets[c]) for c in range(len(targets)) if counts[c] == 1 and targets[c] > 1}
    if singles:
        x, labels = RandomOverSampler(sampling_strategy=singles, random_state=seed).fit_resample(x, labels)
    over = {c: int(targets[c]) for c in range(len(targets)) if 1 < counts[c] < targets[c]}
    if over:
        neighbours = min(SMOTE_NEIGHBOURS, min(int(counts[c]) for c in over) - 1)
        smote = SMOTE(sampling_strategy=over, k_neighbors=neighbours, random_state=seed)
        x, labels = smote.fit_resample(x, labels)
    return np.asarray(x, dtype=np.float32), np.asarray(labels)


def repeat_evenly(extra: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` rows drawn from ``extra`` (m, d) so that each row appears floor or ceil(count / m) times."""
    order = rng.permutation(len(extra))
    return extra[np.resize(order, count)]


def balance(x: np.ndarray, n_samples: int = DEFAULT_SAMPLES, n_clusters: int = DEFAULT_CLUSTERS, seed: int = 0,
            extra: np.ndarray | None = None, extra_share: float = 0.0) -> Balanced:
    """Balance one region's frames ``x`` (n, d) to ``n_samples`` rows.

    ``extra`` (m, d) are hand-picked faces (bookmarks) that must matter however few they are: they fill
    ``extra_share`` of the result (each repeated evenly), and the corpus clusters share the rest equally.
    Deterministic for a given ``seed``.
    """
    x = np.asarray(x, dtype=np.float32)
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"need at least 2 frames of shape (n, d) to balance, got {x.shape}")
    if not 0.0 <= extra_share < 1.0:
        raise ValueError(f"extra_share must be in [0, 1), got {extra_share}")
    n_extra = round(extra_share * n_samples) if extra is not None and len(extra) else 0

    labels = cluster(x, n_clusters, seed)
    k = int(labels.max()) + 1
    sizes = np.bincount(labels, minlength=k)
    targets = even_targets(n_samples - n_extra, k)
    xb, lb = resample_clusters(x, labels, targets, seed)
    if n_extra:
        assert extra is not None
        rows = repeat_evenly(np.asarray(extra, dtype=np.float32), n_extra, np.random.default_rng(seed))
        xb = np.concatenate([xb, rows])
        lb = np.concatenate([lb, np.full(n_extra, k)])
    log.debug("balanced %d frames in %d clusters (sizes %d..%d) to %d samples (%d extra)",
              len(x), k, sizes.min(), sizes.max(), len(xb), n_extra)
    return Balanced(x=np.clip(xb, 0.0, 1.0), labels=lb, cluster_sizes=sizes)
