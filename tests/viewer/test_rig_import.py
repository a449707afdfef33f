"""Rig import: the bundle matches the real OBJs within its stated error; bad folders and files get clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onmodel.errors import InputFormatError
from onmodel.viewer.obj import read_obj, read_obj_vertices
from onmodel.viewer.rig import Rig
from onmodel.viewer.rig_import import build_bundle, import_rig
from tests.viewer.viewer_helpers import SUBSET

#: The error the bundle promises (viewer/rigs/ict/SOURCE.md): float16 deltas up to 3.8 cm round by < 0.001 cm.
STATED_MAX_ERROR_CM = 0.001


def _positions(bundle: dict, prefix: str, k: int) -> np.ndarray:
    """Vertex positions of shape ``k`` rebuilt from the bundle's sparse deltas."""
    out = bundle["neutral"].astype(np.float64)
    lo, hi = bundle[f"{prefix}_offsets"][k], bundle[f"{prefix}_offsets"][k + 1]
    out[bundle[f"{prefix}_vertices"][lo:hi]] += bundle[f"{prefix}_deltas"][lo:hi].astype(np.float64)
    return out


def test_subset_bundle_matches_the_objs(subset_bundle: dict, ict_dir: Path) -> None:
    b = subset_bundle
    assert tuple(b["shape_names"]) == tuple(sorted(SUBSET))
    assert b["shape_deltas"].dtype == np.float16
    assert float(b["max_error_cm"]) <= STATED_MAX_ERROR_CM
    neutral = read_obj_vertices(ict_dir / "generic_neutral_mesh.obj")
    assert np.abs(b["neutral"] - neutral).max() < 1e-5
    for k, name in enumerate(b["shape_names"]):
        target = read_obj_vertices(ict_dir / f"{name}.obj")
        assert np.abs(_positions(b, "shape", k) - target).max() <= float(b["max_error_cm"]) + 1e-9, name
        # Only moving vertices are stored: far fewer than the whole head.
        assert b["shape_offsets"][k + 1] - b["shape_offsets"][k] < len(neutral)
    for k, name in enumerate(b["identity_names"]):
        target = read_obj_vertices(ict_dir / f"{name}.obj")
        assert np.abs(_positions(b, "identity", k) - target).max() <= float(b["max_error_cm"]) + 1e-9, name


def test_triangles_and_parts(subset_bundle: dict, ict_dir: Path) -> None:
    b = subset_bundle
    faces = [line.split()[1:] for line in (ict_dir / "generic_neutral_mesh.obj").read_text().splitlines()
             if line.startswith("f ")]
    assert len(b["triangles"]) == sum(len(f) - 2 for f in faces)  # quads split in two, triangles kept
    names = list(b["part_names"])
    for part in ("face", "head", "teeth", "gums_tongue", "sclera_left", "iris_left", "lashes", "mouth_socket",
                 "eye_socket_left", "cornea_left", "lacrimal_fluid"):
        assert part in names
    ranges = b["part_triangle_ranges"]
    assert ranges[0, 0] == 0 and ranges[:, 1].max() == len(b["triangles"])
    assert (ranges[1:, 0] == ranges[:-1, 1]).all()  # parts tile the triangle list
    teeth = b["triangles"][slice(*ranges[names.index("teeth")])]
    assert teeth.min() >= 17039 and teeth.max() <= 21450  # the kit's documented teeth range
    mouth = b["triangles"][slice(*ranges[names.index("mouth_socket")])]
    assert mouth.min() >= 11248 and mouth.max() <= 13293


def test_committed_bundle_matches_the_objs(ict_dir: Path) -> None:
    rig = Rig.load()
    assert rig.n_shapes == 53 and len(rig.identity_names) == 4
    assert rig.max_error_cm <= STATED_MAX_ERROR_CM
    for name in ("jawOpen", "eyeBlink_R", "cheekPuff_L"):
        k = rig.shape_names.index(name)
        target = read_obj_vertices(ict_dir / f"{name}.obj")
        assert np.abs(rig.neutral + rig.shape_delta(k) - target).max() <= rig.max_error_cm + 1e-6, name
    target = read_obj_vertices(ict_dir / "identity001.obj")
    c = np.zeros(4, np.float32)
    c[1] = 1.0
    assert np.abs(rig.identity_base(c) - target).max() <= rig.max_error_cm + 1e-6


def test_import_writes_a_loadable_bundle(ict_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "rig.npz"
    import_rig(ict_dir, out, shapes=("jawOpen", "browInnerUp_L", "browInnerUp_R"))
    rig = Rig.load(out)
    assert rig.shape_names == ("browInnerUp_L", "browInnerUp_R", "jawOpen")
    # browInnerUp drives both halves; everything the subset lacks is unmapped.
    pairs = {(c, rig.shape_names[s]) for c, s in zip(rig.map_channels, rig.map_shapes, strict=True)}
    from onmodel.schema import INDEX

    assert pairs == {(INDEX["browInnerUp"], "browInnerUp_L"), (INDEX["browInnerUp"], "browInnerUp_R"),
                     (INDEX["jawOpen"], "jawOpen")}
    assert "tongueOut" in rig.unmapped() and "jawOpen" not in rig.unmapped()


# -- bad input: small malformed OBJ folders ------------------------------------------------------------------------

QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nusemtl M_Face\nf 1/1 2/2 3/3 4/4\n"


def _rig_folder(tmp_path: Path, neutral: str = QUAD, **targets: str) -> Path:
    folder = tmp_path / "rig"
    folder.mkdir()
    (folder / "neutral.obj").write_text(neutral)
    for name, text in (targets or {"jawOpen": QUAD.replace("v 1 1 0", "v 1 1 0.5")}).items():
        (folder / f"{name}.obj").write_text(text)
    return folder


def test_small_folder_imports(tmp_path: Path) -> None:
    b = build_bundle(_rig_folder(tmp_path))
    assert b["triangles"].tolist() == [[0, 1, 2], [0, 2, 3]]
    assert b["shape_vertices"].tolist() == [2]
    assert np.allclose(b["shape_deltas"].astype(float), [[0, 0, 0.5]])
    assert tuple(b["part_names"]) == ("face",)


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="rig folder not found"):
        build_bundle(tmp_path / "nowhere")


def test_folder_without_neutral(tmp_path: Path) -> None:
    (tmp_path / "jawOpen.obj").write_text(QUAD)
    with pytest.raises(InputFormatError, match="no neutral mesh"):
        build_bundle(tmp_path)


def test_folder_without_targets(tmp_path: Path) -> None:
    folder = tmp_path / "rig"
    folder.mkdir()
    (folder / "neutral.obj").write_text(QUAD)
    with pytest.raises(InputFormatError, match="no blendshape targets"):
        build_bundle(folder)


def test_bad_vertex_names_file_and_line(tmp_path: Path) -> None:
    folder = _rig_folder(tmp_path, jawOpen=QUAD.replace("v 1 1 0", "v 1 one 0"))
    with pytest.raises(InputFormatError) as err:
        build_bundle(folder)
    assert err.value.path == folder / "jawOpen.obj" and err.value.line == 3 and err.value.field == "v"
    assert "jawOpen.obj:3" in str(err.value)


def test_short_vertex_line(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="3 coordinates") as err:
        build_bundle(_rig_folder(tmp_path, neutral=QUAD.replace("v 1 0 0", "v 1 0")))
    assert err.value.line == 2


def test_face_out_of_range(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="vertex 9") as err:
        build_bundle(_rig_folder(tmp_path, neutral=QUAD.replace("f 1/1 2/2 3/3 4/4", "f 1 2 9")))
    assert err.value.line == 6 and err.value.field == "f"


def test_face_with_two_corners(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="at least 3"):
        read_obj(_rig_folder(tmp_path, neutral=QUAD + "f 1 2\n") / "neutral.obj")


def test_target_with_other_topology(tmp_path: Path) -> None:
    folder = _rig_folder(tmp_path, jawOpen=QUAD + "v 2 2 2\n")
    with pytest.raises(InputFormatError, match="5 vertices, the neutral has 4"):
        build_bundle(folder)


def test_nan_vertex(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="NaN"):
        build_bundle(_rig_folder(tmp_path, jawOpen=QUAD.replace("v 1 1 0", "v 1 nan 0")))


def test_empty_obj(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="no vertices"):
        build_bundle(_rig_folder(tmp_path, jawOpen="# nothing here\n"))


def test_override_table(tmp_path: Path) -> None:
    folder = _rig_folder(tmp_path)
    table = tmp_path / "map.toml"
    table.write_text('[map]\njawOpen = []\nmouthClose = "jawOpen"\n')
    b = build_bundle(folder, override_table=table)
    from onmodel.schema import INDEX

    assert b["map_channels"].tolist() == [INDEX["mouthClose"]]
    table.write_text('[map]\njawOpne = "jawOpen"\n')
    with pytest.raises(InputFormatError, match="not an ARKit blendshape name") as err:
        build_bundle(folder, override_table=table)
    assert err.value.field == "map.jawOpne"
    table.write_text('[map]\njawOpen = "noSuchShape"\n')
    with pytest.raises(InputFormatError, match="noSuchShape"):
        build_bundle(folder, override_table=table)
    table.write_text("[map\n")
    with pytest.raises(InputFormatError, match="not valid TOML"):
        build_bundle(folder, override_table=table)
