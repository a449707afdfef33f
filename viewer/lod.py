"""A lighter level of detail of a mesh part: fewer triangles over the same surface, and the linear map that carries
any per-vertex quantity of the full mesh (position, normal, colour, every morph target's deltas) onto it.

The triangles come from quadric edge collapse (``fast_simplification``); each vertex it leaves is then tied to the
point nearest to it on the full triangles around the vertices it merged, as barycentric weights over that triangle's
three vertices. Applying those weights to the base face puts the light mesh back onto the full surface, and applying
them to a morph target's deltas moves it as the full mesh moves: blendshapes are linear, so the light face under
weights w is the map of the full face under w.

    lod = LevelOfDetail.of(vertices, triangles, keep=0.3)
    lod.apply(vertices)            # (n_light, 3) on the full surface
    lod.triangles                  # (m, 3) into lod's vertices
"""

from __future__ import annotations

from dataclasses import dataclass

import fast_simplification
import numpy as np
import scipy.sparse


@dataclass(frozen=True)
class LevelOfDetail:
    """``triangles`` (m, 3) over ``n`` light vertices, and ``weights``: the (n, n_full) sparse map, three barycentric
    weights a row summing to 1, from the full mesh's vertices to the light ones."""

    triangles: np.ndarray
    weights: scipy.sparse.csr_matrix

    @classmethod
    def of(cls, vertices: np.ndarray, triangles: np.ndarray, keep: float) -> LevelOfDetail:
        """The level of ``triangles`` (indices into ``vertices``, (n_full, 3)) keeping about ``keep`` of them."""
        if not 0 < keep <= 1:
            raise ValueError(f"keep must be in (0, 1], got {keep}")
        used, local = np.unique(triangles, return_inverse=True)
        faces = local.reshape(-1, 3)
        points = np.asarray(vertices, np.float32)[used]
        if keep < 1:
            _, _, collapses = fast_simplification.simplify(points, faces, target_reduction=1.0 - keep,
                                                           return_collapses=True)
            points, faces, merged_into = fast_simplification.replay_simplification(points, faces.astype(np.int32),
                                                                                   collapses)
        else:
            merged_into = np.arange(len(used))
        rows, bary = _nearest_on_own_triangles(np.asarray(vertices, np.float64), triangles, used,
                                               np.asarray(points, np.float64), np.asarray(merged_into, np.int64))
        n = len(points)
        weights = scipy.sparse.csr_matrix((bary.ravel(), (np.repeat(np.arange(n), 3), rows.ravel())),
                                          shape=(n, len(vertices)))
        return cls(np.asarray(faces, np.int64), weights)

    @property
    def n_vertices(self) -> int:
        return int(self.weights.shape[0])

    def apply(self, values: np.ndarray) -> np.ndarray:
        """A per-vertex array of the full mesh, (n_full, …), on the light vertices, (n, …), float32."""
        values = np.asarray(values)
        flat = values.reshape(len(values), -1).astype(np.float64)
        return np.asarray(self.weights @ flat, np.float32).reshape(self.n_vertices, *values.shape[1:])


def _nearest_on_own_triangles(vertices: np.ndarray, triangles: np.ndarray, used: np.ndarray, points: np.ndarray,
                              merged_into: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each light vertex (``points``), the three full vertices of the triangle nearest to it among the triangles
    around the full vertices merged into it (``merged_into``: per vertex of ``used``, its light vertex), and the
    barycentric weights of the nearest point there, (n, 3) each. Only its own triangles: where two surfaces touch
    (the teeth of a closed jaw), the nearest of all would tie a vertex to the other surface and its motion."""
    corner_of = np.repeat(np.arange(len(triangles)), 3)
    owner = merged_into[np.searchsorted(used, triangles.ravel())]  # the light vertex of each triangle corner
    tri = triangles[corner_of]
    bary, dist = _closest_on_triangles(points[owner], vertices[tri])
    order = np.lexsort((dist, owner))
    first = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
    rows = np.zeros((len(points), 3), np.int64)
    best = np.zeros((len(points), 3))
    rows[owner[first]], best[owner[first]] = tri[first], bary[first]
    return rows, best


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric weights (n, 3) of the point of each triangle (n, 3, 3) nearest to each point (n, 3), and the
    squared distance (n,): the plane's foot where it falls inside, else the nearest point of the nearest edge."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    candidates = [_on_plane(p, a, b, c)]
    for (i, u), (j, w) in (((0, a), (1, b)), ((1, b), (2, c)), ((2, c), (0, a))):
        t = _along_segment(p, u, w)
        bary = np.zeros((len(p), 3))
        bary[:, i], bary[:, j] = 1 - t, t
        candidates.append(bary)
    best_bary = np.zeros((len(p), 3))
    best = np.full(len(p), np.inf)
    for bary in candidates:
        ok = np.all(bary >= -1e-9, axis=1)
        q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
        dist = np.where(ok, np.sum((p - q) ** 2, axis=1), np.inf)
        better = dist < best
        best_bary[better], best[better] = bary[better], dist[better]
    return best_bary, best


def _on_plane(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric weights of each point's foot on its triangle's plane (any sign; NaN-free for degenerate ones,
    which then come out negative and lose to their edges)."""
    e0, e1, d = b - a, c - a, p - a
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    d20, d21 = (d * e0).sum(1), (d * e1).sum(1)
    det = d00 * d11 - d01 * d01
    safe = np.where(det > 1e-30, det, 1.0)
    v = np.where(det > 1e-30, (d11 * d20 - d01 * d21) / safe, -1.0)
    w = np.where(det > 1e-30, (d00 * d21 - d01 * d20) / safe, -1.0)
    return np.stack([1 - v - w, v, w], axis=1)


def _along_segment(p: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Where on segment u→w (0..1) each point's nearest point lies."""
    e = w - u
    length = (e * e).sum(1)
    t = ((p - u) * e).sum(1) / np.where(length > 0, length, 1.0)
    return np.clip(t, 0.0, 1.0)
