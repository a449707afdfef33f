"""S1/S2/S3 follow the paper's rules: the active set (x > tau), the ±tau intervals clipped to [0, 1], the S3 radius."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from onmodel.refine.sampling import (
    DEFAULT_CHANNELS,
    TAU,
    Kind,
    active_channels,
    sample_neighbourhood,
    sample_s1,
    sample_s2,
    select_bookmarks,
)
from onmodel.schema import INDEX, check_face


def _face(**values: float) -> np.ndarray:
    x = np.zeros(52, np.float32)
    for name, v in values.items():
        x[INDEX[name]] = v
    return x


def test_active_set_is_strictly_above_tau_most_active_first_and_skips_gaze() -> None:
    x = _face(jawOpen=0.6, mouthSmileLeft=0.151, browInnerUp=0.15, eyeLookUpLeft=0.9, cheekPuff=0.3)
    act = active_channels(x)
    assert [int(i) for i in act] == [INDEX["jawOpen"], INDEX["cheekPuff"], INDEX["mouthSmileLeft"]]
    # gaze channels are sampled only when asked for explicitly
    assert INDEX["eyeLookUpLeft"] in active_channels(x, channels=np.arange(52))
    assert INDEX["eyeLookUpLeft"] not in DEFAULT_CHANNELS


def test_s1_moves_one_active_axis_within_its_clipped_interval(expressive: np.ndarray) -> None:
    rng = np.random.default_rng(1)
    for x0 in expressive:
        act = active_channels(x0)
        faces, axes = sample_s1(x0, act, 200, rng)
        changed = faces != x0[None, :]
        assert changed.sum(axis=1).max() == 1
        for face, axis in zip(faces, axes, strict=True):
            assert axis in act
            others = np.delete(np.arange(52), axis)
            assert np.array_equal(face[others], x0[others])
            lo, hi = max(0.0, x0[axis] - TAU), min(1.0, x0[axis] + TAU)
            assert lo - 1e-6 <= face[axis] <= hi + 1e-6
        # every active axis gets its share
        counts = np.array([(axes == a).sum() for a in act])
        assert counts.max() - counts.min() <= 1


def test_s1_and_s2_values_are_uniform_over_the_clipped_interval() -> None:
    x0 = _face(jawOpen=0.95, mouthSmileRight=0.5)  # jawOpen's interval is clipped at 1
    rng = np.random.default_rng(7)
    faces, axes = sample_s1(x0, active_channels(x0), 2000, rng)
    jaw = faces[axes == INDEX["jawOpen"], INDEX["jawOpen"]]
    assert jaw.min() >= 0.8 - 1e-6 and jaw.max() <= 1.0
    assert stats.kstest(jaw, stats.uniform(loc=0.8, scale=0.2).cdf).pvalue > 1e-3
    s2 = sample_s2(x0, active_channels(x0), 2000, rng)
    smile = s2[:, INDEX["mouthSmileRight"]]
    assert stats.kstest(smile, stats.uniform(loc=0.35, scale=0.3).cdf).pvalue > 1e-3


def test_s2_moves_all_active_axes_at_once_and_nothing_else(expressive: np.ndarray) -> None:
    rng = np.random.default_rng(2)
    for x0 in expressive:
        act = active_channels(x0)
        faces = sample_s2(x0, act, 100, rng)
        inactive = np.setdiff1d(np.arange(52), act)
        assert np.array_equal(faces[:, inactive], np.repeat(x0[None, inactive], 100, axis=0))
        lo, hi = np.clip(x0[act] - TAU, 0, 1), np.clip(x0[act] + TAU, 0, 1)
        assert np.all(faces[:, act] >= lo - 1e-6) and np.all(faces[:, act] <= hi + 1e-6)
        # "all at once": a typical S2 face has moved on every active axis
        assert np.mean((faces[:, act] != x0[act]).all(axis=1)) > 0.95


def test_s3_keeps_bookmarks_within_the_radius_nearest_first(expressive: np.ndarray) -> None:
    x0 = expressive[0]
    rng = np.random.default_rng(3)
    marks = np.clip(x0[None, :] + rng.normal(0, 0.08, (40, 52)), 0, 1).astype(np.float32)
    dist = np.linalg.norm(marks - x0, axis=1)
    radius = float(np.median(dist))
    got = select_bookmarks(x0, marks, radius)
    assert len(got) == int((dist <= radius).sum())
    got_dist = np.linalg.norm(got - x0, axis=1)
    assert np.all(got_dist <= radius) and np.all(np.diff(got_dist) >= 0)
    assert len(select_bookmarks(x0, marks, radius, limit=3)) == 3
    assert len(select_bookmarks(x0, None)) == 0


def test_neighbourhood_holds_x0_raw_samples_their_projections_and_near_bookmarks(expressive: np.ndarray,
                                                                                 manifold) -> None:
    x0 = expressive[3]
    far = np.ones(52, np.float32)
    near = np.clip(x0 + 0.05, 0, 1)
    hood = sample_neighbourhood(x0, manifold.project, size=30, bookmarks=np.stack([far, near]), seed=0)
    assert abs(len(hood) - 30) <= 2
    assert np.array_equal(hood.faces[0], x0) and hood.kind[0] == Kind.X0 and not hood.projected[0]
    # each projected row is the manifold's projection of its raw origin
    proj = np.flatnonzero(hood.projected)
    assert len(proj) == int(((hood.kind != Kind.S3) & hood.raw).sum())
    expect = manifold.project(hood.faces[hood.origin[proj]])
    np.testing.assert_allclose(hood.faces[proj], expect, atol=1e-6)
    assert np.all(hood.raw[hood.origin[proj]])
    # S3: the near bookmark is in, the far one is not; bookmarks are kept as they are
    s3 = hood.faces[hood.kind == Kind.S3]
    assert len(s3) == 1 and np.allclose(s3[0], near)
    # S1 and S2 share the raw samples about evenly
    n1, n2 = (int(((hood.kind == k) & hood.raw).sum()) for k in (Kind.S1, Kind.S2))
    assert n1 >= 1 and n2 >= 1 and abs(n1 - n2) <= 1
    # raw samples reach off the manifold, their projections are on it
    d = np.linalg.norm(manifold.distance(hood.faces), axis=1)
    raw_samples = hood.raw & (hood.kind != Kind.X0) & (hood.kind != Kind.S3)
    assert np.median(d[proj]) < np.median(d[raw_samples])


def test_neighbourhood_is_seeded(expressive: np.ndarray) -> None:
    a = sample_neighbourhood(expressive[1], None, size=20, seed=5)
    b = sample_neighbourhood(expressive[1], None, size=20, seed=5)
    c = sample_neighbourhood(expressive[1], None, size=20, seed=6)
    assert np.array_equal(a.faces, b.faces)
    assert not np.array_equal(a.faces, c.faces)


def test_a_face_with_nothing_active_samples_every_channel_near_neutral() -> None:
    hood = sample_neighbourhood(np.zeros(52), None, size=20, seed=0)
    assert hood.fallback and set(hood.active.tolist()) == set(DEFAULT_CHANNELS.tolist())
    assert hood.faces.max() <= TAU + 1e-6
    assert np.all(hood.faces[:, np.setdiff1d(np.arange(52), DEFAULT_CHANNELS)] == 0)


@pytest.mark.parametrize("bad, word", [(np.full(51, 0.1), "52"), ([0.1] * 51 + [float("nan")], "non-finite"),
                                       ("face", "52"), ([[0.1] * 52], "shape")])
def test_a_bad_face_is_refused_with_the_reason(bad: object, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        check_face(bad)
    with pytest.raises(ValueError):
        sample_neighbourhood(bad, None)  # type: ignore[arg-type]


def test_too_small_a_neighbourhood_is_refused() -> None:
    with pytest.raises(ValueError, match="at least"):
        sample_neighbourhood(np.full(52, 0.5), None, size=3)
