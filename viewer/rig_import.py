"""Build a compact rig bundle (``.npz``) from a folder of blendshape OBJs that share one topology.

The folder holds a neutral mesh, expression targets and, optionally, identity targets (``identity000.obj`` ...), as in
the ICT-FaceKit layout. The bundle keeps

* the neutral vertices (float32) and its triangles (quads split), sorted into parts (skin, eyes, teeth, lashes ...)
  with one triangle range per part, for materials;
* per target, only the vertices that move (``|delta| > tolerance`` on any axis), with their deltas in float16 when the
  rounding stays within ``max_error`` (else float32); the largest error against the OBJs is measured and stored;
* the shape names and the ARKit name map (see :mod:`onmodel.viewer.name_map`);
* the 68 landmark vertices when the folder has ICT's ``vertex_indices.json`` (the renderer paints brows from them).

Bundle keys (format ``onmodel-rig`` version 1) are listed in :data:`BUNDLE_KEYS`; :mod:`onmodel.viewer.rig` loads it.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from onmodel.errors import InputFormatError
from onmodel.viewer.name_map import build_name_map, read_override_table
from onmodel.viewer.obj import ObjMesh, read_obj, read_obj_vertices

log = logging.getLogger(__name__)

FORMAT = "onmodel-rig"
VERSION = 1
#: Deltas at or below this (cm, on every axis) are OBJ rounding noise (the files print 6 significant digits).
DEFAULT_TOLERANCE_CM = 1e-4
#: float16 deltas are kept when their rounding error stays within this (cm); 0.005 cm = 0.05 mm, far below a pixel.
DEFAULT_MAX_ERROR_CM = 5e-3
DEFAULT_NEUTRAL_NAMES = ("generic_neutral_mesh.obj", "neutral.obj")
IDENTITY_PATTERN = re.compile(r"^identity\d+$")

BUNDLE_KEYS = (
    "format", "version", "source",
    "neutral", "triangles", "part_names", "part_triangle_ranges",
    "shape_names", "shape_offsets", "shape_vertices", "shape_deltas",
    "identity_names", "identity_offsets", "identity_vertices", "identity_deltas",
    "map_channels", "map_shapes", "landmarks", "max_error_cm", "tolerance_cm",
)

# ICT-FaceKit layout (its documentation, see viewer/rigs/ict/SOURCE.md): the part of each material group, and the
# vertex ranges that split its back-of-head group into head, mouth socket and eye sockets.
ICT_MATERIAL_PARTS = {
    "M_Face": "face", "M_BackHead": "head", "M_GumsTongue": "gums_tongue", "M_Teeth": "teeth",
    "M_ScleraLeft": "sclera_left", "M_IrisLeft": "iris_left", "M_ScleraRight": "sclera_right",
    "M_IrisRight": "iris_right", "M_LacrimalFluid": "lacrimal_fluid", "M_EyeBlend": "eye_blend",
    "M_EyeOcclusion": "eye_occlusion", "M_EyeLashes": "lashes",
}
ICT_VERTEX_RANGE_PARTS = (("mouth_socket", 11248, 13293), ("eye_socket_left", 13294, 13677),
                          ("eye_socket_right", 13678, 14061))
#: The cornea's half angle seen from the eyeball centre (the iris disc reaches about 24° on ICT's eyes).
CORNEA_HALF_ANGLE_DEG = 21.0


@dataclass(frozen=True)
class SparseShapes:
    """Targets as deltas of their moving vertices: shape k owns rows ``offsets[k]:offsets[k+1]`` of ``vertices``
    (n_nonzero,) and ``deltas`` (n_nonzero, 3)."""

    names: tuple[str, ...]
    offsets: np.ndarray
    vertices: np.ndarray
    deltas: np.ndarray


def find_neutral(folder: Path, neutral: str | Path | None) -> Path:
    """The neutral mesh: ``neutral`` (relative to ``folder`` unless absolute) or a conventional name in ``folder``."""
    if neutral is not None:
        path = Path(neutral) if Path(neutral).is_absolute() else folder / neutral
        if not path.is_file():
            raise InputFormatError("neutral mesh not found", path=path)
        return path
    for name in DEFAULT_NEUTRAL_NAMES:
        if (folder / name).is_file():
            return folder / name
    raise InputFormatError(f"no neutral mesh (looked for {', '.join(DEFAULT_NEUTRAL_NAMES)}; pass --neutral FILE)",
                           path=folder)


def list_targets(folder: Path, neutral: Path) -> tuple[list[Path], list[Path]]:
    """(expression targets, identity targets) among the folder's OBJs, sorted by name."""
    others = sorted(p for p in folder.glob("*.obj") if p.resolve() != neutral.resolve())
    identities = [p for p in others if IDENTITY_PATTERN.match(p.stem)]
    expressions = [p for p in others if not IDENTITY_PATTERN.match(p.stem)]
    if not expressions:
        raise InputFormatError("no blendshape targets (.obj files besides the neutral)", path=folder)
    return expressions, identities


def assign_parts(mesh: ObjMesh) -> tuple[np.ndarray, tuple[str, ...]]:
    """Part index per triangle (n_triangles,) and part names: ICT's parts when the materials are ICT's, else one
    part per material group."""
    if set(mesh.materials) <= set(ICT_MATERIAL_PARTS):
        names = [ICT_MATERIAL_PARTS[m] for m in mesh.materials]
        part = mesh.triangle_material.copy()
        for name, first, last in ICT_VERTEX_RANGE_PARTS:
            inside = ((mesh.triangles >= first) & (mesh.triangles <= last)).all(axis=1)
            if inside.any():
                names.append(name)
                part[inside] = len(names) - 1
        for side in ("left", "right"):
            cornea = _cornea_triangles(mesh, part, names, side)
            if cornea.any():
                names.append(f"cornea_{side}")
                part[cornea] = len(names) - 1
        return part, tuple(names)
    return mesh.triangle_material.copy(), mesh.materials


def _cornea_triangles(mesh: ObjMesh, part: np.ndarray, names: list[str], side: str) -> np.ndarray:
    """Mask (n_triangles,) of the sclera triangles over the iris: ICT's eyeball is a sphere whose front (the cornea)
    is see-through in its textures; drawn opaque it would hide the iris mesh behind it."""
    try:
        sclera, iris = names.index(f"sclera_{side}"), names.index(f"iris_{side}")
    except ValueError:
        return np.zeros(len(part), bool)
    v = mesh.vertices
    sclera_tri = part == sclera
    sclera_v = np.unique(mesh.triangles[sclera_tri])
    # Least-squares sphere through the sclera: |p|² = 2 p·c + (r² − |c|²).
    a = np.c_[2 * v[sclera_v], np.ones(len(sclera_v))]
    centre = np.linalg.lstsq(a, (v[sclera_v] ** 2).sum(axis=1), rcond=None)[0][:3]
    axis = v[np.unique(mesh.triangles[part == iris])].mean(axis=0) - centre
    axis /= np.linalg.norm(axis)
    rel = v[mesh.triangles] - centre  # (n_triangles, 3 corners, 3)
    cos = (rel @ axis) / np.linalg.norm(rel, axis=2)
    return sclera_tri & (cos > np.cos(np.radians(CORNEA_HALF_ANGLE_DEG))).all(axis=1)


def sparse_deltas(neutral: np.ndarray, targets: Iterable[tuple[str, np.ndarray]], tolerance: float
                  ) -> tuple[SparseShapes, float]:
    """Keep each target's moving vertices; also return the largest dropped delta (cm)."""
    names, offsets, vertices, deltas = [], [0], [], []
    dropped = 0.0
    for name, target in targets:
        delta = target - neutral
        size = np.abs(delta).max(axis=1)
        moving = np.flatnonzero(size > tolerance)
        dropped = max(dropped, float(np.delete(size, moving).max(initial=0.0)))
        names.append(name)
        vertices.append(moving.astype(np.int32))
        deltas.append(delta[moving])
        offsets.append(offsets[-1] + len(moving))
    shapes = SparseShapes(names=tuple(names), offsets=np.array(offsets, np.int64),
                          vertices=np.concatenate(vertices) if vertices else np.zeros(0, np.int32),
                          deltas=np.concatenate(deltas) if deltas else np.zeros((0, 3)))
    return shapes, dropped


def compact_dtype(deltas: np.ndarray, max_error: float) -> tuple[np.ndarray, float]:
    """``deltas`` as float16 when that keeps the error within ``max_error`` cm, else float32; and that error."""
    stored = deltas.astype(np.float16)
    error = float(np.abs(stored.astype(np.float64) - deltas).max(initial=0.0))
    if error > max_error:
        stored = deltas.astype(np.float32)
        error = float(np.abs(stored.astype(np.float64) - deltas).max(initial=0.0))
    return stored, error


def read_landmarks(folder: Path, n_vertices: int) -> np.ndarray:
    """ICT's 68 landmark vertices from ``vertex_indices.json`` (empty when the file is absent)."""
    path = folder / "vertex_indices.json"
    if not path.is_file():
        return np.zeros(0, np.int32)
    try:
        data = json.loads(path.read_text())
        landmarks = np.asarray(data["idx_to_landmark_verts"], dtype=np.int64)
    except (ValueError, KeyError, TypeError) as err:
        raise InputFormatError(f"cannot read landmark indices: {err}", path=path,
                               field="idx_to_landmark_verts") from err
    if landmarks.ndim != 1 or (landmarks < 0).any() or (landmarks >= n_vertices).any():
        raise InputFormatError(f"landmark indices must be vertex indices below {n_vertices}", path=path,
                               field="idx_to_landmark_verts")
    return landmarks.astype(np.int32)


def _read_targets(paths: list[Path], n_vertices: int, progress: bool) -> Iterable[tuple[str, np.ndarray]]:
    from tqdm import tqdm

    for path in tqdm(paths, desc="reading targets", unit="obj", disable=not progress):
        vertices = read_obj_vertices(path)
        if len(vertices) != n_vertices:
            raise InputFormatError(f"target has {len(vertices)} vertices, the neutral has {n_vertices}: not the same "
                                   "topology", path=path, field="v")
        yield path.stem, vertices


def build_bundle(folder: str | Path, *, neutral: str | Path | None = None, override_table: str | Path | None = None,
                 shapes: Iterable[str] | None = None, tolerance: float = DEFAULT_TOLERANCE_CM,
                 max_error: float = DEFAULT_MAX_ERROR_CM, progress: bool = False) -> dict[str, np.ndarray]:
    """The bundle arrays for the rig in ``folder`` (see :data:`BUNDLE_KEYS`).

    ``shapes`` limits the expression targets to those names (for quick tests); ``override_table`` is a TOML name map
    that overrides the ARKit naming rules.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFormatError("rig folder not found", path=folder)
    neutral_path = find_neutral(folder, neutral)
    expressions, identities = list_targets(folder, neutral_path)
    if shapes is not None:
        wanted = set(shapes)
        missing = wanted - {p.stem for p in expressions}
        if missing:
            raise InputFormatError(f"no target named {', '.join(sorted(missing))}", path=folder)
        expressions = [p for p in expressions if p.stem in wanted]
    mesh = read_obj(neutral_path)
    n_vertices = len(mesh.vertices)
    part, part_names = assign_parts(mesh)
    order = np.argsort(part, kind="stable")
    counts = np.bincount(part, minlength=len(part_names))
    ends = np.cumsum(counts)

    expr, dropped_e = sparse_deltas(mesh.vertices, _read_targets(expressions, n_vertices, progress), tolerance)
    ident, dropped_i = sparse_deltas(mesh.vertices, _read_targets(identities, n_vertices, progress), tolerance)
    expr_deltas, err_e = compact_dtype(expr.deltas, max_error)
    ident_deltas, err_i = compact_dtype(ident.deltas, max_error)
    neutral32 = mesh.vertices.astype(np.float32)
    err_n = float(np.abs(neutral32 - mesh.vertices).max())
    # A vertex's stored position is neutral + delta: both roundings add, and a dropped delta counts whole.
    max_err = max(err_n + max(err_e, dropped_e), err_n + max(err_i, dropped_i))
    overrides = read_override_table(override_table) if override_table is not None else None
    channels, shape_idx = build_name_map(expr.names, overrides)
    log.info("rig %s: %d vertices, %d triangles, %d shapes (%d moving entries), %d identities, max error %.2e cm",
             folder, n_vertices, len(mesh.triangles), len(expr.names), len(expr.vertices), len(ident.names), max_err)
    return {
        "format": np.array(FORMAT), "version": np.array(VERSION), "source": np.array(folder.name),
        "neutral": neutral32,
        "triangles": mesh.triangles[order].astype(np.int32),
        "part_names": np.array(part_names, dtype=str),
        "part_triangle_ranges": np.stack([ends - counts, ends], axis=1).astype(np.int64),
        "shape_names": np.array(expr.names, dtype=str), "shape_offsets": expr.offsets,
        "shape_vertices": expr.vertices, "shape_deltas": expr_deltas,
        "identity_names": np.array(ident.names, dtype=str), "identity_offsets": ident.offsets,
        "identity_vertices": ident.vertices, "identity_deltas": ident_deltas,
        "map_channels": channels, "map_shapes": shape_idx,
        "landmarks": read_landmarks(folder, n_vertices),
        "max_error_cm": np.array(max_err), "tolerance_cm": np.array(tolerance),
    }


def import_rig(folder: str | Path, output: str | Path, **options: object) -> dict[str, np.ndarray]:
    """Build the bundle of ``folder`` (see :func:`build_bundle`) and write it, compressed, to ``output``."""
    bundle = build_bundle(folder, **options)  # type: ignore[arg-type]
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with open(output, "wb") as fh:  # an open file keeps numpy from appending ".npz" to the name
        np.savez_compressed(fh, **bundle)  # type: ignore[arg-type]  # numpy's stub types allow_pickle here
    return bundle
