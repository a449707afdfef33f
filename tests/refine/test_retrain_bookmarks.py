"""Retraining with bookmarks (``onmodel train --with-bookmarks DB``) pulls the bookmarked faces onto the manifold.

Two real, short trainings through the training CLI on the bundled corpus, the same flags and seed, one with the
bookmarks added; the refine eval hook then measures the bookmarks under both models.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onmodel.bookmarks import BookmarkStore
from onmodel.cli import main
from onmodel.projector.bookmark_eval import bookmark_distances
from onmodel.refine.sampling import DEFAULT_CHANNELS

# Short: the default model's widths and epochs, 3000 instead of 10000 balanced samples, so fewer gradient steps; the
# bookmarks get 0.3 of each region's samples to make up for it. (Measured with this config: share 0.1 moved the six
# bookmarks' mean distance 1.20 -> 1.07, share 0.3 -> 0.70; with the full default training share 0.1 took them
# 1.16 -> 0.75. Six faces need steps as well as weight; see the refine report.)
_SHORT = ["--epochs", "150", "--samples", "3000", "--grid", "top=12-6-12", "--grid", "bottom=16-8-16", "--quiet"]
_SHARE = ["--bookmark-share", "0.3"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, expressive: np.ndarray) -> tuple[Path, Path, Path]:
    """(bookmark db, model trained without the bookmarks, model trained with them)."""
    folder = tmp_path_factory.mktemp("retrain")
    db = folder / "bookmarks.sqlite"
    with BookmarkStore(db) as store:
        # a character's own expressions, unknown to the general manifold: real corpus faces with three more
        # muscles pulled hard (the way a person pushes a face off the manifold while refining it)
        for i, x0 in enumerate(expressive[:6]):
            rng = np.random.default_rng(i)
            face = x0.copy()
            face[rng.choice(DEFAULT_CHANNELS, 3, replace=False)] = rng.uniform(0.6, 1.0, 3)
            store.add(face, f"character {i}", source=x0)
    assert main(["train", "-o", str(folder / "plain"), *_SHORT]) == 0
    assert main(["train", "-o", str(folder / "mine"), *_SHORT, *_SHARE, "--with-bookmarks", str(db)]) == 0
    return db, folder / "plain", folder / "mine"


@pytest.mark.slow
def test_retraining_with_bookmarks_lowers_their_distance_to_the_manifold(trained: tuple[Path, Path, Path],
                                                                         corpus: np.ndarray) -> None:
    db, plain, mine = trained
    result = bookmark_distances(mine, db, baseline=plain, reference=corpus[::20])
    before, after = result.before.total, result.after.total
    assert len(before) == 6
    assert after.mean() < 0.8 * before.mean(), (before, after)
    assert np.sum(after < before) >= 5, (before, after)
    on_before, on_after = result.before.on_manifold, result.after.on_manifold
    assert on_before is not None and on_after is not None and on_after.sum() > on_before.sum()
    text = result.markdown()
    assert "character 0" in text and f"{after.mean():.3f}" in text
    assert result.to_json()["after"]["on_manifold"] == int(on_after.sum())


def test_the_eval_hook_reads_an_empty_store_and_defaults_to_the_bundled_model(tmp_path: Path) -> None:
    db = tmp_path / "empty.sqlite"
    BookmarkStore(db).close()
    result = bookmark_distances(None, db)
    assert result.names == [] and "No bookmarks" in result.markdown()
    assert result.before.version == result.after.version
