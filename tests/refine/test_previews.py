"""Previews in five directions: the farthest supported point along each ray in the map, with ranked muscle changes."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.refine.embedding import MIN_CONFIDENCE, EmbedConfig, Embedding, embed
from onmodel.refine.previews import previews, ranked_changes, ray_to_edge
from onmodel.schema import INDEX


@pytest.fixture(scope="module")
def emb(expressive: np.ndarray, manifold) -> Embedding:
    return embed(expressive[4], manifold, EmbedConfig(size=30))


def test_ray_to_edge_stops_on_the_rectangle() -> None:
    ext = (-1.0, 1.0, -2.0, 2.0)
    np.testing.assert_allclose(ray_to_edge(np.zeros(2), np.array([1.0, 0.0]), ext), [1.0, 0.0])
    np.testing.assert_allclose(ray_to_edge(np.zeros(2), np.array([0.0, -1.0]), ext), [0.0, -2.0])
    d = np.array([1.0, 1.0]) / np.sqrt(2)
    np.testing.assert_allclose(ray_to_edge(np.zeros(2), d, ext), [1.0, 1.0])


def test_ranked_changes_lists_several_muscles_largest_first_with_signed_amounts() -> None:
    before = np.zeros(52)
    after = before.copy()
    after[INDEX["jawOpen"]], after[INDEX["mouthSmileLeft"]], after[INDEX["browInnerUp"]] = 0.4, -0.2, 0.005
    got = ranked_changes(before, after)
    assert [c.name for c in got] == ["jawOpen", "mouthSmileLeft"]  # 0.005 is below the floor
    assert got[0].delta == pytest.approx(0.4) and got[1].delta == pytest.approx(-0.2)


def test_five_previews_72_degrees_apart_inside_the_map_where_it_has_data(emb: Embedding) -> None:
    found = previews(emb)
    assert len(found) == 5
    angles = sorted(p.angle for p in found)
    np.testing.assert_allclose(np.diff(angles), 72.0)
    u0, u1, v0, v1 = emb.extent
    x0 = emb.x0_point
    for p in found:
        assert u0 - 1e-9 <= p.point[0] <= u1 + 1e-9 and v0 - 1e-9 <= p.point[1] <= v1 + 1e-9
        direction = np.array([np.cos(np.radians(p.angle)), np.sin(np.radians(p.angle))])
        step = p.point - x0
        assert np.linalg.norm(step) > 0
        np.testing.assert_allclose(step / np.linalg.norm(step), direction, atol=1e-6)  # on its own ray
        assert emb.confidence(p.point) >= MIN_CONFIDENCE - 1e-9 or not emb.contains(p.point + 1e-6 * direction)
        np.testing.assert_allclose(p.weights, emb.decode(p.point), atol=1e-6)
        # the changes are the real differences from the current face, ranked
        deltas = [c.delta for c in p.changes]
        assert deltas == sorted(deltas, key=lambda d: -abs(d))
        for c in p.changes:
            assert c.delta == pytest.approx(float(p.weights[c.index] - emb.decode(x0)[c.index]), abs=1e-6)
    # the five previews are different faces, each with more than one named muscle
    w = np.stack([p.weights for p in found])
    assert min(np.abs(w[i] - w[j]).max() for i in range(5) for j in range(i)) > 0.01
    assert sum(len(p.changes) >= 2 for p in found) >= 4
    assert "+" in found[0].label() or "-" in found[0].label()


def test_previews_from_any_point_and_a_point_outside_is_clamped(emb: Embedding) -> None:
    far = np.array([emb.extent[1] + 10.0, emb.extent[3] + 10.0])
    found = previews(emb, far)
    assert all(emb.contains(p.point) for p in found)
    with pytest.raises(ValueError):
        previews(emb, [np.inf, 0.0])
