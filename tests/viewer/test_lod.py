"""The lighter level of detail of a rig's parts (onmodel.viewer.lod) and the GLB built with it: fewer triangles, each
light vertex tied to its own part of the full surface, so that it moves as the full mesh does."""

from __future__ import annotations

import numpy as np
import pytest

from onmodel.schema import ARKIT_NAMES, INDEX
from onmodel.viewer.gltf_export import build_glb
from onmodel.viewer.lod import LevelOfDetail
from onmodel.viewer.paint import style_groups
from onmodel.viewer.rig import Rig


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig.load()


def _part(rig: Rig, name: str) -> np.ndarray:
    return next(t for style, t in style_groups(rig).items() if style.name == name)


def _edge_lengths(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return np.concatenate([np.linalg.norm(a - b, axis=1), np.linalg.norm(b - c, axis=1), np.linalg.norm(c - a, axis=1)])


def test_a_light_part_keeps_about_the_share_asked_and_each_vertex_blends_one_of_its_triangles(rig: Rig) -> None:
    teeth = _part(rig, "teeth")
    lod = LevelOfDetail.of(rig.neutral, teeth, 0.4)
    assert 0.35 * len(teeth) <= len(lod.triangles) <= 0.45 * len(teeth)
    assert lod.triangles.min() == 0 and lod.triangles.max() == lod.n_vertices - 1
    weights = lod.weights.toarray()
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-9)
    assert (weights >= -1e-9).all()
    full = {tuple(sorted(t)) for t in teeth.tolist()}
    for row in weights[:: max(1, lod.n_vertices // 200)]:
        corners = tuple(sorted(np.flatnonzero(row > 1e-12).tolist()))
        assert any(set(corners) <= set(t) for t in full), f"vertex blends {corners}, not the corners of one triangle"


def test_keeping_everything_gives_the_parts_own_vertices(rig: Rig) -> None:
    lashes = _part(rig, "lashes")
    lod = LevelOfDetail.of(rig.neutral, lashes, 1.0)
    np.testing.assert_allclose(lod.apply(rig.neutral), rig.neutral[np.unique(lashes)], atol=1e-6)
    assert len(lod.triangles) == len(lashes)
    with pytest.raises(ValueError, match="keep must be in"):
        LevelOfDetail.of(rig.neutral, lashes, 0.0)


def test_light_teeth_open_with_the_jaw_without_a_stretched_triangle(rig: Rig) -> None:
    # The teeth of the closed jaw touch: a light vertex tied to the other row's surface would follow the other jaw
    # and open a long spike between the rows when the mouth opens.
    teeth = _part(rig, "teeth")
    lod = LevelOfDetail.of(rig.neutral, teeth, 0.4)
    weights = np.zeros(len(ARKIT_NAMES), np.float32)
    weights[INDEX["jawOpen"]] = 1.0
    opened = rig.evaluate(weights)
    closed_light, opened_light = lod.apply(rig.neutral), lod.apply(opened)
    stretch = _edge_lengths(opened_light, lod.triangles) / np.maximum(_edge_lengths(closed_light, lod.triangles), 1e-6)
    full_stretch = (_edge_lengths(opened, teeth) / np.maximum(_edge_lengths(rig.neutral, teeth), 1e-6)).max()
    assert stretch.max() <= max(1.5, 1.2 * full_stretch), f"a light edge stretches {stretch.max():.1f}x"
    # and the light rows really part: the lowest tooth vertex drops as the full mesh's does
    drop_full = (opened - rig.neutral)[np.unique(teeth), 1].min()
    drop_light = (opened_light - closed_light)[:, 1].min()
    assert drop_light == pytest.approx(drop_full, rel=0.1)


def test_a_light_glb_has_fewer_vertices_the_same_targets_and_moves_as_the_rig(rig: Rig) -> None:
    import pygltflib

    from onmodel.viewer.gltf_export import GlbSummary

    full, light = build_glb(rig), build_glb(rig, detail={"teeth": 0.4, "gums_tongue": 0.3})
    full_summary, light_summary = GlbSummary.of(full), GlbSummary.of(light)
    teeth, gums = len(np.unique(_part(rig, "teeth"))), len(np.unique(_part(rig, "gums_tongue")))
    assert full_summary.vertices - (teeth + gums) < light_summary.vertices < full_summary.vertices - (teeth + gums) / 2
    assert light_summary.channels == full_summary.channels
    gltf = pygltflib.GLTF2.load_from_bytes(light)
    names = [style.name for style in style_groups(rig)]
    prim = gltf.meshes[0].primitives[names.index("teeth")]
    blob = gltf.binary_blob()
    acc = gltf.accessors[prim.attributes.POSITION]
    view = gltf.bufferViews[acc.bufferView]
    base = np.frombuffer(blob, np.float32, acc.count * 3, view.byteOffset or 0).reshape(-1, 3)
    lod = LevelOfDetail.of(rig.neutral, _part(rig, "teeth"), 0.4)
    np.testing.assert_allclose(base, lod.apply(rig.neutral), atol=1e-5)
    with pytest.raises(ValueError, match="no material group"):
        build_glb(rig, detail={"wisdom_teeth": 0.5})
