"""A small, fast Wavefront OBJ reader for blendshape rigs: vertex positions, faces (split into triangles) and the
material group (``usemtl``) of each face. Texture coordinates and normals are ignored: the rig recomputes normals and
the renderer colours by material.

Blendshape targets share the neutral's topology, so :func:`read_obj_vertices` reads only the ``v`` lines (a few ms for
a 26,719-vertex head, with numpy's C parser); :func:`read_obj` also reads the faces, once, for the neutral.
Errors name the file, the line and the field (:class:`~onmodel.errors.InputFormatError`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from onmodel.errors import InputFormatError

#: Material name given to faces before any ``usemtl`` line.
DEFAULT_MATERIAL = "default"


@dataclass(frozen=True)
class ObjMesh:
    """A triangulated OBJ mesh.

    ``vertices``: (n_vertices, 3) float64; ``triangles``: (n_triangles, 3) int32, 0-based; ``triangle_material``:
    (n_triangles,) int32 index into ``materials`` (names in order of first use).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    triangle_material: np.ndarray
    materials: tuple[str, ...]


def _read_lines(path: Path) -> list[bytes]:
    try:
        return path.read_bytes().splitlines()
    except FileNotFoundError:
        raise InputFormatError("no such OBJ file", path=path) from None
    except OSError as err:
        raise InputFormatError(f"cannot read OBJ file: {err.strerror}", path=path) from err


def _parse_vertices(path: Path, lines: list[bytes]) -> np.ndarray:
    """The (n, 3) positions of the ``v`` lines in ``lines`` (extra columns such as vertex colours are ignored)."""
    numbers = [(i, line[2:]) for i, line in enumerate(lines) if line.startswith(b"v ")]
    if not numbers:
        raise InputFormatError("no vertices ('v' lines)", path=path)
    try:
        return np.loadtxt([text for _, text in numbers], dtype=np.float64, usecols=(0, 1, 2), ndmin=2)
    except ValueError:
        pass
    # The fast path failed: find the first bad line to name it.
    for i, text in numbers:
        fields = text.split()
        if len(fields) < 3:
            raise InputFormatError(f"vertex needs 3 coordinates, got {len(fields)}", path=path, line=i + 1,
                                   field="v") from None
        try:
            [float(f) for f in fields[:3]]
        except ValueError:
            raise InputFormatError(f"vertex coordinate is not a number: {text.decode(errors='replace')!r}",
                                   path=path, line=i + 1, field="v") from None
    raise InputFormatError("unreadable vertices", path=path, field="v")  # pragma: no cover - loadtxt agreed above


def read_obj_vertices(path: str | Path) -> np.ndarray:
    """The vertex positions of an OBJ file, (n_vertices, 3) float64."""
    path = Path(path)
    vertices = _parse_vertices(path, _read_lines(path))
    if not np.isfinite(vertices).all():
        raise InputFormatError("vertex coordinates hold NaN or Inf", path=path, field="v")
    return vertices


def read_obj(path: str | Path) -> ObjMesh:
    """Vertices, triangles (polygons fan-split: a quad abcd gives abc, acd) and per-triangle material groups."""
    path = Path(path)
    lines = _read_lines(path)
    vertices = _parse_vertices(path, lines)
    if not np.isfinite(vertices).all():
        raise InputFormatError("vertex coordinates hold NaN or Inf", path=path, field="v")
    n_vertices = len(vertices)
    materials: dict[str, int] = {}
    current = -1
    triangles: list[tuple[int, int, int]] = []
    triangle_material: list[int] = []
    seen_vertices = 0
    for i, line in enumerate(lines):
        if line.startswith(b"v "):
            seen_vertices += 1
        elif line.startswith(b"usemtl"):
            name = line[6:].strip().decode(errors="replace") or DEFAULT_MATERIAL
            current = materials.setdefault(name, len(materials))
        elif line.startswith(b"f "):
            corners = [_vertex_index(tok, seen_vertices, n_vertices, path, i + 1) for tok in line[2:].split()]
            if len(corners) < 3:
                raise InputFormatError(f"face needs at least 3 vertices, got {len(corners)}", path=path,
                                       line=i + 1, field="f")
            if current < 0:
                current = materials.setdefault(DEFAULT_MATERIAL, len(materials))
            for k in range(1, len(corners) - 1):
                triangles.append((corners[0], corners[k], corners[k + 1]))
                triangle_material.append(current)
    if not triangles:
        raise InputFormatError("no faces ('f' lines)", path=path)
    return ObjMesh(vertices=vertices, triangles=np.array(triangles, dtype=np.int32),
                   triangle_material=np.array(triangle_material, dtype=np.int32), materials=tuple(materials))


def _vertex_index(token: bytes, seen: int, n_vertices: int, path: Path, line: int) -> int:
    """The 0-based vertex index of one face corner (``7``, ``7/3``, ``7//2`` or relative ``-1``)."""
    head = token.split(b"/", 1)[0]
    try:
        index = int(head)
    except ValueError:
        raise InputFormatError(f"face corner {token.decode(errors='replace')!r} is not a vertex index", path=path,
                               line=line, field="f") from None
    resolved = index - 1 if index > 0 else seen + index
    if index == 0 or not 0 <= resolved < n_vertices:
        raise InputFormatError(f"face refers to vertex {index}, but the file has {n_vertices} vertices", path=path,
                               line=line, field="f")
    return resolved
