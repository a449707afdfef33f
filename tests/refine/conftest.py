"""Fixtures for the refine tests: the bundled corpus, the default manifold, a bookmark store in a temp folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onmodel.bookmarks import BookmarkStore
from onmodel.paths import bundled_takes
from onmodel.takes import read_take


@pytest.fixture(scope="session")
def corpus() -> np.ndarray:
    """(n, 52) float32: every frame of the bundled takes."""
    return np.concatenate([read_take(p).weights for p in bundled_takes()])


@pytest.fixture(scope="session")
def expressive(corpus: np.ndarray) -> np.ndarray:
    """(8, 52): real corpus faces with between 4 and 10 channels above 0.15 outside gaze, spread over the takes."""
    from onmodel.refine.sampling import DEFAULT_CHANNELS, TAU

    n_active = (corpus[:, DEFAULT_CHANNELS] > TAU).sum(axis=1)
    rows = np.flatnonzero((n_active >= 4) & (n_active <= 10))
    return corpus[rows[np.linspace(0, len(rows) - 1, 8).astype(int)]]


@pytest.fixture(scope="session")
def manifold():
    """The default model bundle through the projector's run-time API."""
    from onmodel.projector.manifold import Manifold

    return Manifold.load()


@pytest.fixture()
def store(tmp_path: Path):
    with BookmarkStore(tmp_path / "bookmarks.sqlite") as s:
        yield s
