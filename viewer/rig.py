"""A blendshape rig loaded from a bundle (see :mod:`onmodel.viewer.rig_import`), evaluated for ARKit frames.

Evaluation is f = b0 + Σ_k w_k (b_k − b0): the deltas of all shapes live in one dense (n_shapes, 3·n_moving) float32
matrix over the vertices that any shape moves, so a frame is one matrix-vector product plus a scatter. Identities
(other faces on the same topology) change the base: b0' = b0 + Σ_i c_i (identity_i − b0); expressions then add on top.
Normals are area-weighted face normals summed per vertex (a sparse incidence product), recomputed every frame.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from onmodel.errors import BundleError
from onmodel.npz import load_npz
from onmodel.schema import N_CHANNELS
from onmodel.viewer.name_map import mapping_matrix, unmapped_channels
from onmodel.viewer.rig_import import BUNDLE_KEYS, FORMAT, VERSION

log = logging.getLogger(__name__)

#: The committed default rig: ICT-FaceKit (MIT), built by ``onmodel rig import``.
DEFAULT_RIG = Path(__file__).resolve().parent / "rigs" / "ict" / "ict-facekit.npz"

# What a rig bundle may hold, checked from the archive's headers before any array is read, and from the arrays
# before the evaluation matrices are built. ICT-FaceKit, for scale: a 3.5 MB file of 6 MB of arrays, 26,719
# vertices, 53 shapes, 0.4 million moving (shape, vertex) entries, 17 MB of evaluation matrix.
MAX_RIG_FILE_BYTES = 256 << 20
MAX_RIG_ARRAY_BYTES = 1 << 30
MAX_VERTICES = 1 << 20
MAX_TRIANGLES = 1 << 21
MAX_PARTS = 256
#: Expression shapes, and identity shapes, each.
MAX_SHAPES = 1024
#: Moving (shape, vertex) entries of all expression shapes together, and of all identity shapes.
MAX_ENTRIES = 1 << 24
MAX_NAME_CHARS = 256
#: The float32 (n_shapes, 3·n_moving) matrix evaluation multiplies by, for expressions and for identities each.
MAX_BASIS_BYTES = 1 << 30
#: Positions and deltas beyond this many centimetres (1 km) are no face: refused before float32 turns them to Inf.
MAX_COORDINATE_CM = 1e5


def _member_limits() -> dict[str, int]:
    """Bundle key -> the most data bytes its array may hold (8-byte numbers, 4 bytes a character of text); a single
    value may be a name's worth of anything, so that a wrong type gets the type check's clearer error."""
    text, number = 4 * MAX_NAME_CHARS, 8
    limits = {"format": text, "version": text, "source": text, "max_error_cm": text, "tolerance_cm": text,
              "neutral": 3 * number * MAX_VERTICES, "triangles": 3 * number * MAX_TRIANGLES,
              "part_names": text * MAX_PARTS, "part_triangle_ranges": 2 * number * MAX_PARTS,
              "map_channels": number * N_CHANNELS * MAX_SHAPES, "map_shapes": number * N_CHANNELS * MAX_SHAPES,
              "landmarks": number * MAX_VERTICES}
    for prefix in ("shape", "identity"):
        limits |= {f"{prefix}_names": text * MAX_SHAPES, f"{prefix}_offsets": number * (MAX_SHAPES + 1),
                   f"{prefix}_vertices": number * MAX_ENTRIES, f"{prefix}_deltas": 3 * number * MAX_ENTRIES}
    return limits


def _str_list(arr: np.ndarray) -> tuple[str, ...]:
    return tuple(str(s) for s in arr.reshape(-1))


def _check_sparse(arrays: dict[str, np.ndarray], prefix: str, n_vertices: int) -> None:
    names, offsets = arrays[f"{prefix}_names"], arrays[f"{prefix}_offsets"]
    vertices, deltas = arrays[f"{prefix}_vertices"], arrays[f"{prefix}_deltas"]
    if len(names) > MAX_SHAPES:
        raise BundleError(f"{prefix}_names: {len(names)} shapes, more than the {MAX_SHAPES} a rig may have")
    if offsets.shape != (len(names) + 1,) or offsets[0] != 0 or (np.diff(offsets) < 0).any():
        raise BundleError(f"{prefix}_offsets must rise from 0 with one entry per shape plus one")
    if vertices.shape != (offsets[-1],) or deltas.shape != (offsets[-1], 3):
        raise BundleError(f"{prefix}_vertices/{prefix}_deltas do not match {prefix}_offsets")
    if vertices.size and (vertices.min() < 0 or vertices.max() >= n_vertices):
        raise BundleError(f"{prefix}_vertices refer to vertices outside the mesh")
    _check_coordinates(deltas, f"{prefix}_deltas")


def _check_coordinates(values: np.ndarray, key: str) -> None:
    if not np.isfinite(values).all():
        raise BundleError(f"{key} hold NaN or Inf")
    if values.size and float(np.abs(values).max()) > MAX_COORDINATE_CM:
        raise BundleError(f"{key} hold values beyond ±{MAX_COORDINATE_CM:g} cm: not a face")


#: What each bundle array must be before its values are looked at: (numpy kinds, number of dimensions).
_TEXT, _INT, _NUMBER = "US", "iu", "iuf"
_ARRAY_TYPES = {
    "format": (_TEXT, 0), "version": (_INT, 0), "source": (_TEXT, 0), "max_error_cm": (_NUMBER, 0),
    "tolerance_cm": (_NUMBER, 0), "neutral": (_NUMBER, 2), "triangles": (_INT, 2), "part_names": (_TEXT, 1),
    "part_triangle_ranges": (_INT, 2), "map_channels": (_INT, 1), "map_shapes": (_INT, 1), "landmarks": (_INT, 1),
    **{f"{p}_{k}": t for p in ("shape", "identity") for k, t in (("names", (_TEXT, 1)), ("offsets", (_INT, 1)),
                                                                 ("vertices", (_INT, 1)), ("deltas", (_NUMBER, 2)))},
}
_KIND_NAMES = {_TEXT: "text", _INT: "integers", _NUMBER: "numbers"}


def _check_types(arrays: dict[str, np.ndarray]) -> None:
    """BundleError naming the first array of the wrong kind or rank (a string neutral, 0-d names, text versions), or
    text longer than :data:`MAX_NAME_CHARS`."""
    for key, (kinds, ndim) in _ARRAY_TYPES.items():
        arr = arrays[key]
        if arr.dtype.kind not in kinds or arr.ndim != ndim:
            want = f"a single {_KIND_NAMES[kinds][:-1]}" if ndim == 0 else f"a {ndim}-d array of {_KIND_NAMES[kinds]}"
            raise BundleError(f"{key} must be {want}, got {arr.dtype} with shape {arr.shape}")
        if kinds == _TEXT and arr.size and max(len(str(t)) for t in arr.reshape(-1)) > MAX_NAME_CHARS:
            raise BundleError(f"{key}: a name longer than {MAX_NAME_CHARS} characters")


def validate(arrays: dict[str, np.ndarray]) -> None:
    """Raise :class:`BundleError` unless ``arrays`` is a consistent rig bundle."""
    missing = [k for k in BUNDLE_KEYS if k not in arrays]
    if missing:
        raise BundleError(f"not a rig bundle: missing {', '.join(missing)}")
    _check_types(arrays)
    if str(arrays["format"]) != FORMAT or int(arrays["version"]) != VERSION:
        raise BundleError(f"unsupported rig bundle {arrays['format']} v{arrays['version']} (expected {FORMAT} "
                          f"v{VERSION})")
    neutral, triangles = arrays["neutral"], arrays["triangles"]
    if neutral.ndim != 2 or neutral.shape[1] != 3 or not np.isfinite(neutral).all():
        raise BundleError("neutral must be finite (n_vertices, 3)")
    _check_coordinates(neutral, "neutral")
    n = len(neutral)
    if (not len(triangles) or triangles.shape[1] != 3 or triangles.min() < 0 or triangles.max() >= n
            or not np.isfinite(arrays["max_error_cm"])):
        raise BundleError("triangles must be (n_triangles >= 1, 3) vertex indices, with a finite max_error_cm")
    ranges = arrays["part_triangle_ranges"]
    if (ranges.shape != (len(arrays["part_names"]), 2) or (ranges < 0).any() or (ranges > len(triangles)).any()
            or (ranges[:, 0] > ranges[:, 1]).any()):
        raise BundleError("part_triangle_ranges must give one [start, end) triangle range per part, start <= end")
    _check_sparse(arrays, "shape", n)
    _check_sparse(arrays, "identity", n)
    channels, shapes = arrays["map_channels"], arrays["map_shapes"]
    if channels.shape != shapes.shape or (channels.size and (
            channels.min() < 0 or channels.max() >= N_CHANNELS or shapes.min() < 0
            or shapes.max() >= len(arrays["shape_names"]))):
        raise BundleError("map_channels/map_shapes must pair ARKit channels with rig shapes")
    landmarks = arrays["landmarks"]
    if landmarks.size and (landmarks.min() < 0 or landmarks.max() >= n):
        raise BundleError("landmarks refer to vertices outside the mesh")


class VertexNormals:
    """Vertex normals of one triangle mesh: area-weighted face normals summed per vertex through a precomputed sparse
    (n_vertices, n_triangles) incidence matrix, so a frame is one gather, one cross product and one sparse product."""

    def __init__(self, triangles: np.ndarray, n_vertices: int) -> None:
        from scipy import sparse

        self.triangles = np.asarray(triangles, np.int64)
        m = len(self.triangles)
        self._corners = self.triangles.ravel()
        self._incidence = sparse.csr_matrix(
            (np.ones(3 * m, np.float32), (self._corners, np.repeat(np.arange(m), 3))), shape=(n_vertices, m))
        # Scratch buffers, reused every frame: fresh large temporaries cost page faults on every call.
        self._corner_xyz = np.empty((m, 3, 3), np.float32)
        self._a, self._b, self._face = (np.empty((m, 3), np.float32) for _ in range(3))

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """Unit normals (n_vertices, 3) float32 of ``vertices`` (n_vertices, 3); zero where no triangle touches."""
        # np.take is several times faster than fancy indexing here; the cross product is written out for the same
        # reason (np.cross spends more time reshaping than multiplying).
        corners = self._corner_xyz
        np.take(np.asarray(vertices, np.float32), self._corners, axis=0, out=corners.reshape(-1, 3))
        a, b, face = self._a, self._b, self._face
        np.subtract(corners[:, 1], corners[:, 0], out=a)
        np.subtract(corners[:, 2], corners[:, 0], out=b)
        np.multiply(a[:, 1], b[:, 2], out=face[:, 0])
        face[:, 0] -= a[:, 2] * b[:, 1]
        np.multiply(a[:, 2], b[:, 0], out=face[:, 1])
        face[:, 1] -= a[:, 0] * b[:, 2]
        np.multiply(a[:, 0], b[:, 1], out=face[:, 2])
        face[:, 2] -= a[:, 1] * b[:, 0]
        normals = np.asarray(self._incidence @ face, np.float32)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        return normals


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit vertex normals (n_vertices, 3) float32 (see :class:`VertexNormals`; reuse one of those per mesh)."""
    return VertexNormals(triangles, len(vertices))(vertices)


class Rig:
    """A loaded rig. Arrays: ``neutral`` (n_vertices, 3) float32, ``triangles`` (n_triangles, 3) int32, parts as
    ``part_names`` with [start, end) rows of ``part_triangle_ranges``; ``shape_names`` (n_shapes); identities."""

    def __init__(self, arrays: dict[str, np.ndarray], path: Path | None = None) -> None:
        validate(arrays)
        self.path = path
        self.source = str(arrays["source"])
        self.neutral = arrays["neutral"].astype(np.float32)
        self.triangles = arrays["triangles"].astype(np.int32)
        self.part_names = _str_list(arrays["part_names"])
        self.part_triangle_ranges = arrays["part_triangle_ranges"].astype(np.int64)
        self.shape_names = _str_list(arrays["shape_names"])
        self.identity_names = _str_list(arrays["identity_names"])
        self.landmarks = arrays["landmarks"].astype(np.int64)
        self.max_error_cm = float(arrays["max_error_cm"])
        self.map_channels = arrays["map_channels"].astype(np.int64)
        self.map_shapes = arrays["map_shapes"].astype(np.int64)
        #: (n_shapes, 52): rig weights = arkit_to_shapes @ ARKit weights.
        self.arkit_to_shapes = mapping_matrix(self.map_channels, self.map_shapes, len(self.shape_names))
        self.moving, self.basis = self._dense_basis(arrays, "shape")
        self.identity_moving, self.identity_basis = self._dense_basis(arrays, "identity")

    @classmethod
    def load(cls, path: str | Path | None = None) -> Rig:
        """Load and validate a bundle (the default ICT rig when ``path`` is None): a regular file within the limits
        above, each array checked from its header before it is read (:mod:`onmodel.npz`)."""
        path = Path(path) if path is not None else DEFAULT_RIG
        if not path.exists():
            raise BundleError(f"{path}: no such rig bundle")
        arrays = load_npz(path, _member_limits(), lambda problem: BundleError(f"{path}: not a readable rig bundle "
                                                                             f"({problem})"),
                          max_file_bytes=MAX_RIG_FILE_BYTES, owner="a rig bundle",
                          max_total_bytes=MAX_RIG_ARRAY_BYTES)
        try:
            return cls(arrays, path)
        except BundleError as err:
            raise BundleError(f"{path}: {err}") from err

    @staticmethod
    def _dense_basis(arrays: dict[str, np.ndarray], prefix: str) -> tuple[np.ndarray, np.ndarray]:
        """(moving vertices (n_moving,), basis (n_shapes, 3·n_moving) float32): row k holds shape k's deltas as
        x0, y0, z0, x1, ... (shape-major: ``w @ basis`` streams the matrix once, in order)."""
        offsets, vertices = arrays[f"{prefix}_offsets"], arrays[f"{prefix}_vertices"].astype(np.int64)
        deltas = arrays[f"{prefix}_deltas"].astype(np.float32)
        moving, row = np.unique(vertices, return_inverse=True)
        if 12 * (len(offsets) - 1) * len(moving) > MAX_BASIS_BYTES:
            raise BundleError(f"{len(offsets) - 1} {prefix} shapes over {len(moving)} moving vertices need more than "
                              f"the {MAX_BASIS_BYTES >> 20} MiB of evaluation matrix a rig may have")
        shape = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
        basis = np.zeros((len(offsets) - 1, len(moving), 3), np.float32)
        basis[shape, row] = deltas
        return moving, basis.reshape(len(offsets) - 1, -1)

    @property
    def n_vertices(self) -> int:
        return len(self.neutral)

    @property
    def n_shapes(self) -> int:
        return len(self.shape_names)

    def unmapped(self) -> list[str]:
        """ARKit channels this rig has no shape for."""
        return unmapped_channels(self.map_channels)

    def shape_weights(self, arkit: np.ndarray) -> np.ndarray:
        """Rig shape weights (…, n_shapes) for ARKit weights (…, 52)."""
        arkit = np.asarray(arkit, np.float32)
        if arkit.shape[-1] != N_CHANNELS:
            raise ValueError(f"ARKit weights must have {N_CHANNELS} channels, got shape {arkit.shape}")
        return arkit @ self.arkit_to_shapes.T

    def identity_base(self, coefficients: np.ndarray | None) -> np.ndarray:
        """The base face b0 + Σ c_i (identity_i − b0), (n_vertices, 3) float32; the neutral for None."""
        base = self.neutral.copy()
        if coefficients is None:
            return base
        c = np.asarray(coefficients, np.float32).ravel()
        if c.shape != (len(self.identity_names),):
            raise ValueError(f"this rig has {len(self.identity_names)} identity shapes, got {c.size} coefficients")
        base[self.identity_moving] += (c @ self.identity_basis).reshape(-1, 3)
        return base

    def evaluate_shapes(self, weights: np.ndarray, base: np.ndarray | None = None,
                        out: np.ndarray | None = None) -> np.ndarray:
        """Vertices (n_vertices, 3) float32 for rig shape weights (n_shapes,), on ``base`` (default: neutral).

        ``out`` (n_vertices, 3) float32 is reused when given; only the moving vertices are rewritten when it already
        holds ``base`` elsewhere, which is how the renderer calls it.
        """
        w = np.asarray(weights, np.float32)
        if w.shape != (self.n_shapes,):
            raise ValueError(f"expected {self.n_shapes} shape weights, got shape {w.shape}")
        base = self.neutral if base is None else base
        if out is None:
            out = base.copy()
        out[self.moving] = np.take(base, self.moving, axis=0) + (w @ self.basis).reshape(-1, 3)
        return out

    def evaluate(self, arkit: np.ndarray, base: np.ndarray | None = None, out: np.ndarray | None = None
                 ) -> np.ndarray:
        """Vertices (n_vertices, 3) float32 for ARKit weights (52,) through the name map."""
        return self.evaluate_shapes(self.shape_weights(arkit), base=base, out=out)

    def shape_delta(self, k: int) -> np.ndarray:
        """The dense delta (n_vertices, 3) float32 of shape ``k`` (b_k − b0)."""
        delta = np.zeros_like(self.neutral)
        delta[self.moving] = self.basis[k].reshape(-1, 3)
        return delta

    def part_triangles(self, name: str) -> np.ndarray:
        """The triangles (n, 3) of one part."""
        try:
            start, end = self.part_triangle_ranges[self.part_names.index(name)]
        except ValueError:
            raise KeyError(f"rig has no part {name!r} (parts: {', '.join(self.part_names)})") from None
        return self.triangles[start:end]


def identity_preset(n: int, n_identities: int, scale: float = 2.5) -> np.ndarray | None:
    """Identity coefficients for face number ``n``: None (the generic neutral) for 0, else a reproducible mix of the
    identity shapes with coefficients in ±``scale`` (the range where ICT's faces differ visibly)."""
    if n < 0:
        raise ValueError(f"identity number must be >= 0, got {n}")
    if n == 0 or n_identities == 0:
        return None
    return np.random.default_rng(n).uniform(-scale, scale, n_identities).astype(np.float32)
