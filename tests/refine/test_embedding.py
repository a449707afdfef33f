"""Real GPy GPLVM fits on real neighbourhoods from the bundled corpus, decoded and mapped with the default manifold."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from onmodel.projector.distances import distances
from onmodel.refine.embedding import EmbedConfig, Embedding, embed, pca_init
from onmodel.refine.sampling import Kind


@pytest.fixture(scope="module")
def embeddings(expressive: np.ndarray, manifold) -> list[Embedding]:
    return [embed(x0, manifold, EmbedConfig(size=30 if i % 2 else 60, seed=i)) for i, x0 in
            enumerate(expressive[::2])]


def test_decoding_at_a_samples_latent_point_returns_that_sample(embeddings: list[Embedding]) -> None:
    for emb in embeddings:
        rec = emb.decode(emb.latent)
        err = np.abs(rec - emb.neighbourhood.faces).max(axis=1)
        assert np.median(err) < 0.01, np.median(err)
        assert np.quantile(err, 0.9) < 0.05, np.quantile(err, 0.9)


def test_x0_sits_at_its_own_face_among_its_raw_samples(embeddings: list[Embedding]) -> None:
    for emb in embeddings:
        hood = emb.neighbourhood
        assert np.abs(emb.decode(emb.x0_point) - emb.x0).max() < 0.03
        assert emb.contains(emb.x0_point)
        # x0 is a raw face: in the plane it is nearer its own single-axis S1 variations than the projections
        d = np.linalg.norm(emb.latent - emb.x0_point, axis=1)
        s1 = (hood.kind == Kind.S1) & hood.raw
        assert d[s1].mean() < d[hood.projected].mean()


def test_distance_map_is_low_near_projected_samples_and_high_near_raw_ones(embeddings: list[Embedding],
                                                                          manifold) -> None:
    for emb in embeddings:
        hood = emb.neighbourhood
        at = emb.map_at(emb.latent)
        raw = hood.raw & (hood.kind != Kind.X0)
        assert np.median(at[hood.projected]) < np.median(at[raw])
        # the map is the projector's distance of the decoded face: it follows the samples' own distances
        true, _ = distances(manifold, hood.faces)
        assert stats.spearmanr(at, true).statistic > 0.6
        assert emb.distance_map.shape == (64, 64) and np.all(np.isfinite(emb.distance_map))


def test_confidence_is_high_among_the_samples_and_fades_far_away(embeddings: list[Embedding]) -> None:
    emb = embeddings[0]
    assert np.median(emb.confidence(emb.latent)) > 0.9
    far = emb.x0_point + 50.0 * (emb.extent[1] - emb.extent[0])
    assert emb.confidence(far) < 0.05
    # far from every sample the GP falls back to the neighbourhood's mean face
    np.testing.assert_allclose(emb.decode(far), emb.neighbourhood.faces.mean(axis=0), atol=1e-3)


def test_decode_accepts_one_point_or_many_and_stays_in_range(embeddings: list[Embedding]) -> None:
    emb = embeddings[1]
    pts = np.random.default_rng(0).uniform(-10, 10, (200, 2))
    many = emb.decode(pts)
    assert many.shape == (200, 52) and many.dtype == np.float32
    assert many.min() >= 0.0 and many.max() <= 1.0
    np.testing.assert_allclose(emb.decode(pts[7]), many[7], atol=1e-6)
    with pytest.raises(ValueError, match="finite"):
        emb.decode([np.nan, 0.0])


def test_the_same_neighbourhood_gives_the_same_plane(expressive: np.ndarray, manifold) -> None:
    a = embed(expressive[5], manifold, EmbedConfig(size=20, seed=3))
    b = embed(expressive[5], manifold, EmbedConfig(size=20, seed=3))
    np.testing.assert_array_equal(a.latent, b.latent)
    np.testing.assert_array_equal(a.distance_map, b.distance_map)


def test_pca_init_is_deterministic_unit_variance_and_survives_a_flat_neighbourhood() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=(20, 52))
    x = pca_init(y)
    np.testing.assert_allclose(x.std(axis=0), 1.0)
    np.testing.assert_array_equal(pca_init(y), x)
    # the sign does not depend on the order the faces come in
    perm = rng.permutation(20)
    np.testing.assert_allclose(pca_init(y[perm]), x[perm], atol=1e-9)
    line = np.outer(np.linspace(0, 1, 10), np.ones(52))  # spread along one direction only
    x_line = pca_init(line)
    assert np.all(np.isfinite(x_line)) and x_line[:, 1].std() > 0


def test_the_fit_is_bounded_and_timed(expressive: np.ndarray, manifold) -> None:
    emb = embed(expressive[2], manifold, EmbedConfig(size=30, max_iters=5))
    assert emb.timings.fit > 0 and emb.timings.map > 0 and emb.timings.total >= emb.timings.fit
    assert np.all(np.isfinite(emb.latent))
