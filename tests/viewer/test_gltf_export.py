"""``onmodel rig export``: the GLB read back by independent readers (trimesh; pygltflib for the accessors), its morph
target names against the rig's name map, and one morph target's deltas against the rig's own evaluation."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onmodel.schema import ARKIT_NAMES, INDEX
from onmodel.viewer.gltf_export import NORMAL_TOLERANCE, POSITION_TOLERANCE_CM
from onmodel.viewer.paint import style_groups
from onmodel.viewer.rig import Rig, VertexNormals, identity_preset


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig.load()


@pytest.fixture(scope="module")
def glb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("glb") / "face.glb"
    done = subprocess.run([sys.executable, "-m", "onmodel.cli", "rig", "export", "-o", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"wrote {out}" in done.stdout
    out.with_suffix(".txt").write_text(done.stdout)  # what the command said, for the report's test
    return out


def _accessor(gltf, index: int) -> np.ndarray:
    """A float accessor's values, dense (zeros with its sparse rows applied), read with pygltflib's JSON."""
    acc = gltf.accessors[index]
    blob = gltf.binary_blob()
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]

    def view(i: int, dtype: type, n: int) -> np.ndarray:
        bv = gltf.bufferViews[i]
        return np.frombuffer(blob, dtype, n, bv.byteOffset or 0)

    values = (view(acc.bufferView, np.float32, acc.count * width).reshape(acc.count, width).copy()
              if acc.bufferView is not None else np.zeros((acc.count, width), np.float32))
    if acc.sparse is not None:
        dtype = {5123: np.uint16, 5125: np.uint32}[acc.sparse.indices.componentType]
        rows = view(acc.sparse.indices.bufferView, dtype, acc.sparse.count)
        assert (np.diff(rows.astype(np.int64)) > 0).all(), "sparse indices must rise strictly"
        values[rows] = view(acc.sparse.values.bufferView, np.float32, acc.sparse.count * width).reshape(-1, width)
    return values


def test_trimesh_reads_one_geometry_per_material_with_the_viewers_vertices(glb: Path, rig: Rig) -> None:
    import trimesh

    scene = trimesh.load(glb, force="scene", process=False)
    groups = style_groups(rig)
    counts = sorted(len(np.unique(t)) for t in groups.values())
    assert sorted(len(g.vertices) for g in scene.geometry.values()) == counts
    assert sorted(len(g.faces) for g in scene.geometry.values()) == sorted(len(t) for t in groups.values())
    # The scene is in metres (the rig in cm): the head is about a quarter of a metre tall.
    height = scene.bounds[1, 1] - scene.bounds[0, 1]
    assert 0.15 < height < 0.5


def test_morph_targets_are_the_rigs_arkit_channels_then_its_identities(glb: Path, rig: Rig) -> None:
    import pygltflib

    gltf = pygltflib.GLTF2.load(str(glb))
    (mesh,) = gltf.meshes
    mapped = [name for c, name in enumerate(ARKIT_NAMES) if c in set(rig.map_channels.tolist())]
    assert mapped == [n for n in ARKIT_NAMES if n not in rig.unmapped()]
    assert mesh.extras["targetNames"] == mapped + list(rig.identity_names)
    assert all(len(p.targets) == len(mapped) + len(rig.identity_names) for p in mesh.primitives)
    info = gltf.scenes[gltf.scene].extras["onmodel"]
    assert info["channels"] == mapped
    assert len(info["identityPresets"]) >= 2 and info["identityPresets"][0] == [0.0] * len(rig.identity_names)


def test_the_report_is_true_of_the_file_and_says_what_it_lacks(glb: Path, rig: Rig) -> None:
    import pygltflib

    said = glb.with_suffix(".txt").read_text()
    gltf = pygltflib.GLTF2.load(str(glb))
    written = sum(gltf.accessors[p.attributes.POSITION].count for p in gltf.meshes[0].primitives)
    drawn = len(np.unique(np.concatenate(list(style_groups(rig).values()))))
    assert drawn < rig.n_vertices  # the see-through helpers are left out
    assert (f": {written:,} vertices ({drawn:,} of the rig's {rig.n_vertices:,}, {written - drawn:,} of them twice, "
            f"on a seam between two materials; the other {rig.n_vertices - drawn:,} are see-through helpers") in said
    info = gltf.scenes[gltf.scene].extras["onmodel"]
    assert info["missingChannels"] == [n for n in ARKIT_NAMES if n not in gltf.meshes[0].extras["targetNames"]]
    assert info["missingChannels"] == ["tongueOut"] and "51 ARKit morph targets (no tongueOut" in said
    low, high = info["identityWeightRange"]
    assert low < -1 and high > 1  # wider than an importer's default 0..1, and every preset lies inside it
    assert all(low <= w <= high for preset in info["identityPresets"] for w in preset)
    assert any(abs(w) > 1 for preset in info["identityPresets"] for w in preset)


def test_jaw_open_target_matches_the_rig_evaluated_at_weight_one(glb: Path, rig: Rig) -> None:
    import pygltflib

    gltf = pygltflib.GLTF2.load(str(glb))
    (mesh,) = gltf.meshes
    slot = mesh.extras["targetNames"].index("jawOpen")
    weights = np.zeros(len(ARKIT_NAMES), np.float32)
    weights[INDEX["jawOpen"]] = 1.0
    expected = rig.evaluate(weights) - rig.neutral
    normals_of = VertexNormals(np.concatenate(list(style_groups(rig).values())), rig.n_vertices)
    expected_normals = normals_of(rig.neutral + expected) - normals_of(rig.neutral)
    moved = 0
    for prim, triangles in zip(mesh.primitives, style_groups(rig).values(), strict=True):
        verts = np.unique(triangles)
        base = _accessor(gltf, prim.attributes.POSITION)
        np.testing.assert_allclose(base, rig.neutral[verts], atol=1e-6)
        delta = _accessor(gltf, prim.targets[slot]["POSITION"])
        np.testing.assert_allclose(delta, expected[verts], atol=POSITION_TOLERANCE_CM + 1e-6)
        moved += int((np.abs(delta).max(axis=1) > 0.1).sum())
        normals = _accessor(gltf, prim.targets[slot]["NORMAL"])
        np.testing.assert_allclose(normals, expected_normals[verts], atol=NORMAL_TOLERANCE + 1e-6)
    assert moved > 1000  # the jaw really opens: a thousand vertices move by more than a millimetre


def test_identity_bakes_into_the_base(tmp_path: Path, rig: Rig) -> None:
    import pygltflib

    out = tmp_path / "face3.glb"
    done = subprocess.run([sys.executable, "-m", "onmodel.cli", "rig", "export", "-o", str(out), "--identity", "3"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    gltf = pygltflib.GLTF2.load(str(out))
    skin = np.unique(next(iter(style_groups(rig).values())))
    base = _accessor(gltf, gltf.meshes[0].primitives[0].attributes.POSITION)
    np.testing.assert_allclose(base, rig.identity_base(identity_preset(3, len(rig.identity_names)))[skin], atol=1e-5)
    # Face 3's preset is the base itself now; face 0 undoes it.
    presets = gltf.scenes[0].extras["onmodel"]["identityPresets"]
    assert presets[3] == [0.0] * len(rig.identity_names)
    assert np.allclose(presets[0], -identity_preset(3, len(rig.identity_names)), atol=1e-5)


def test_glb_header_and_bad_arguments(glb: Path, tmp_path: Path) -> None:
    magic, version, length = struct.unpack("<4sII", glb.read_bytes()[:12])
    assert (magic, version, length) == (b"glTF", 2, glb.stat().st_size)
    for args, message in ((["--identity", "-1"], "--identity must be >= 0"),
                          ([str(tmp_path / "missing.npz")], "no such rig bundle")):
        done = subprocess.run([sys.executable, "-m", "onmodel.cli", "rig", "export", *args, "-o",
                               str(tmp_path / "x.glb")], capture_output=True, text=True, timeout=120)
        assert done.returncode != 0 and message in done.stderr and "Traceback" not in done.stderr


def test_degenerate_triangles_get_a_unit_fallback_normal(rig: Rig) -> None:
    """A vertex whose only triangle has no area used to export a zero-length normal (glTF requires unit normals)."""
    import pygltflib

    from onmodel.viewer.gltf_export import FALLBACK_NORMAL, build_glb

    with np.load(rig.path) as data:
        arrays = {k: data[k] for k in data.files}
    n = len(arrays["neutral"])
    face = list(arrays["part_names"]).index("face")
    end = int(arrays["part_triangle_ranges"][face, 1])
    arrays["neutral"] = np.vstack([arrays["neutral"], np.repeat(arrays["neutral"][:1], 3, axis=0)])
    arrays["triangles"] = np.insert(arrays["triangles"], end, [n, n + 1, n + 2], axis=0)
    ranges = arrays["part_triangle_ranges"].copy()
    ranges[face, 1] += 1
    ranges[face + 1:] += 1
    arrays["part_triangle_ranges"] = ranges
    gltf = pygltflib.GLTF2.load_from_bytes(build_glb(Rig(arrays)))
    skin = gltf.meshes[0].primitives[0]
    normals = _accessor(gltf, skin.attributes.NORMAL)
    assert np.isfinite(normals).all()
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-4)
    positions = _accessor(gltf, skin.attributes.POSITION)
    collapsed = np.flatnonzero((positions == arrays["neutral"][n]).all(axis=1))
    assert len(collapsed) >= 3 and (normals[collapsed[-3:]] == FALLBACK_NORMAL).all()
    for prim in gltf.meshes[0].primitives:
        for target in prim.targets:
            assert np.isfinite(_accessor(gltf, target["NORMAL"])).all()
