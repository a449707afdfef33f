"""A 2D GPLVM embedding of a face's neighbourhood: decode latent points, colour the plane by distance to the manifold.

The paper fits a Gaussian-process latent variable model over the sampled faces so that a person can drag a point
through a 2D plane and see a face for every position. Here:

* the GPLVM is GPy's (isotropic RBF kernel over 2 latent dimensions, Gaussian noise), fitted on the centred faces,
  its latent points initialised by PCA with a fixed sign convention so the same neighbourhood gives the same plane;
* BLAS runs single-threaded during the fit (threadpoolctl): on 2 shared cores a threaded BLAS is 10-50x slower here;
* decoding a latent point is the GP posterior mean (plus the faces' mean), clipped to [0, 1];
* the distance map is the projector's distance of the decoded face, over a square grid covering the samples.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from onmodel.projector.distances import ManifoldLike, distances
from onmodel.refine.sampling import DEFAULT_SIZE, TAU, Neighbourhood, sample_neighbourhood
from onmodel.schema import check_face

log = logging.getLogger(__name__)

#: Cells per side of the distance map.
GRID = 64
#: The optimiser's iteration bound: fits of 10-120 faces converge well within it (see benchmarks/refine_embed.py).
MAX_ITERS = 200
#: Room left around the samples in the map, as a fraction of their latent extent on each side.
MARGIN = 0.15
#: Where the GP's posterior variance is below this share of its prior variance, the embedding "has data".
MIN_CONFIDENCE = 0.5


@dataclass(frozen=True)
class EmbedConfig:
    """How a neighbourhood is sampled and embedded."""

    size: int = DEFAULT_SIZE
    tau: float = TAU
    seed: int = 0
    grid: int = GRID
    max_iters: int = MAX_ITERS
    margin: float = MARGIN


@dataclass
class Timings:
    """Seconds spent in each step of :func:`embed`."""

    sample: float = 0.0
    fit: float = 0.0
    map: float = 0.0

    @property
    def total(self) -> float:
        return self.sample + self.fit + self.map


@dataclass
class Embedding:
    """A fitted embedding of one neighbourhood.

    ``latent`` (n, 2): the latent point of each face of ``neighbourhood`` (row 0 is x0). ``extent``
    (u_min, u_max, v_min, v_max): the square the map covers. ``distance_map`` (grid, grid) float32: total distance to
    the manifold (L2 over the per-region distances) of the face decoded at each cell centre, row i at ``v[i]``,
    column j at ``u[j]``; ``region_maps`` (grid, grid, n_regions) the same per region; ``confidence_map`` (grid, grid)
    the same for :meth:`confidence`.
    """

    neighbourhood: Neighbourhood
    latent: np.ndarray
    extent: tuple[float, float, float, float]
    distance_map: np.ndarray
    region_maps: np.ndarray
    regions: tuple[str, ...]
    model_version: str
    timings: Timings
    confidence_map: np.ndarray
    _mean: np.ndarray = field(repr=False)
    _inducing: np.ndarray = field(repr=False)
    _alpha: np.ndarray = field(repr=False)
    _variance: float = field(repr=False)
    _lengthscale: float = field(repr=False)
    _kinv: np.ndarray = field(repr=False)

    @property
    def x0(self) -> np.ndarray:
        """(52,) the face the neighbourhood was built around."""
        return self.neighbourhood.x0

    @property
    def x0_point(self) -> np.ndarray:
        """(2,) the latent point of x0."""
        return self.latent[0].copy()

    @property
    def grid(self) -> int:
        return int(self.distance_map.shape[0])

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(u (grid,), v (grid,)): the latent coordinates of the map's cell centres."""
        return _cell_centres(self.extent, self.grid)

    def decode(self, z: Any) -> np.ndarray:
        """Weights (52,) / (n, 52) at latent point(s) ``z`` (2,) / (n, 2): the GP posterior mean, clipped to [0, 1]."""
        single = np.ndim(z) == 1
        # The GP mean k(z, X) @ K^-1 Y with GPy's fitted RBF kernel, written out: one small matmul, no GPy overhead.
        out = np.clip(self._k(z) @ self._alpha + self._mean, 0.0, 1.0).astype(np.float32)
        return out[0] if single else out

    def confidence(self, z: Any) -> np.ndarray:
        """1 - posterior variance / prior variance of the GP at latent point(s) ``z`` (2,) / (n, 2): near 1 among
        the samples, 0 far from them (where every decoded face falls back to the neighbourhood's mean face)."""
        k = self._k(z)
        var = self._variance - np.einsum("ij,jk,ik->i", k, self._kinv, k)
        out = np.clip(1.0 - var / self._variance, 0.0, 1.0)
        return out[0] if np.ndim(z) == 1 else out

    def _k(self, z: Any) -> np.ndarray:
        """(n, n_samples) kernel between latent points ``z`` and the samples' latent points."""
        pts = np.asarray(z, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(pts)):
            raise ValueError("latent point must be finite")
        sq = ((pts[:, None, :] - self._inducing[None, :, :]) ** 2).sum(-1)
        return self._variance * np.exp(-0.5 * sq / self._lengthscale**2)

    def map_at(self, z: Any) -> np.ndarray:
        """Distance-map value of the cell holding each latent point ``z`` (2,) or (n, 2); points outside clamp."""
        pts = np.asarray(z, dtype=np.float64).reshape(-1, 2)
        i, j = self.cell_of(pts)
        vals = self.distance_map[i, j]
        return vals[0] if np.ndim(z) == 1 else vals

    def cell_of(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) indices of the map cells holding latent points ``pts`` (n, 2), clamped to the map."""
        u0, u1, v0, v1 = self.extent
        g = self.grid
        j = np.clip(((pts[:, 0] - u0) / (u1 - u0) * g).astype(int), 0, g - 1)
        i = np.clip(((pts[:, 1] - v0) / (v1 - v0) * g).astype(int), 0, g - 1)
        return i, j

    def contains(self, z: Any) -> bool:
        """Whether latent point ``z`` (2,) lies inside the map."""
        u, v = np.asarray(z, dtype=np.float64).reshape(2)
        u0, u1, v0, v1 = self.extent
        return bool(u0 <= u <= u1 and v0 <= v <= v1)


def pca_init(faces: np.ndarray, dim: int = 2) -> np.ndarray:
    """Deterministic PCA latent start (n, dim) of ``faces`` (n, d): unit variance, sign fixed by the largest loading."""
    centred = faces - faces.mean(axis=0)
    u, s, vt = np.linalg.svd(centred, full_matrices=False)
    x = u[:, :dim] * s[:dim]
    for c in range(min(dim, vt.shape[0])):
        if vt[c, np.argmax(np.abs(vt[c]))] < 0:
            x[:, c] = -x[:, c]
    if x.shape[1] < dim:
        x = np.pad(x, ((0, 0), (0, dim - x.shape[1])))
    std = x.std(axis=0)
    flat = std < 1e-9
    # A neighbourhood spread along fewer than `dim` directions would leave a latent axis with no gradient to follow.
    x[:, flat] = np.linspace(-1.0, 1.0, len(x))[:, None] * 1e-3
    return (x - x.mean(axis=0)) / np.where(flat, 1e-3, std)


def fit_gplvm(faces: np.ndarray, max_iters: int = MAX_ITERS) -> tuple[np.ndarray, dict[str, Any]]:
    """Fit a 2D GPLVM to ``faces`` (n, 52); returns the latent points (n, 2) and the decoder's arrays.

    The decoder dict holds ``mean`` (52,), ``inducing`` (n, 2), ``alpha`` (n, 52), ``variance``, ``lengthscale``
    and ``kinv`` (n, n), the inverse of the noisy kernel matrix (for the posterior variance).
    """
    import GPy  # heavy (3 s to import): only where a fit happens

    y = np.asarray(faces, dtype=np.float64)
    mean = y.mean(axis=0)
    # Faces of a neighbourhood differ by a few tenths at most: scaled to unit variance, GPy's O(1) starting
    # hyperparameters fit the data instead of settling on "it is all noise".
    scale = float(np.sqrt((y - mean).var(axis=0).mean())) or 1.0
    centred = (y - mean) / scale
    with threadpool_limits(limits=1):
        kernel = GPy.kern.RBF(2, variance=1.0, lengthscale=1.0, ARD=False)
        model = GPy.models.GPLVM(centred, 2, X=pca_init(y), kernel=kernel)
        model.Gaussian_noise.variance = 0.01
        # A noise floor keeps K well conditioned when samples nearly coincide (x0 and its projection often do).
        model.Gaussian_noise.variance.constrain_bounded(1e-6, 1.0, warning=False)
        model.optimize(max_iters=max_iters, messages=False)
        latent = np.array(model.X.values, dtype=np.float64)
        alpha = np.array(model.posterior.woodbury_vector, dtype=np.float64) * scale
        kinv = np.array(model.posterior.woodbury_inv, dtype=np.float64)
    decoder = {"mean": mean, "inducing": latent.copy(), "alpha": alpha,
               "variance": float(model.kern.variance.values[0]),
               "lengthscale": float(model.kern.lengthscale.values[0]), "kinv": kinv}
    log.debug("GPLVM fit: %d faces, log-likelihood %.2f, lengthscale %.3f, noise %.2e", len(y),
              float(model.log_likelihood()), decoder["lengthscale"], float(model.Gaussian_noise.variance.values[0]))
    return latent, decoder


def square_extent(points: np.ndarray, margin: float = MARGIN) -> tuple[float, float, float, float]:
    """A square (u_min, u_max, v_min, v_max) around ``points`` (n, 2), ``margin`` of its side added on each side."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2.0
    half = max(float((hi - lo).max()) / 2.0, 1e-6) * (1.0 + 2.0 * margin)
    return (float(centre[0] - half), float(centre[0] + half), float(centre[1] - half), float(centre[1] + half))


def _cell_centres(extent: tuple[float, float, float, float], grid: int) -> tuple[np.ndarray, np.ndarray]:
    u0, u1, v0, v1 = extent
    steps = (np.arange(grid) + 0.5) / grid
    return u0 + steps * (u1 - u0), v0 + steps * (v1 - v0)


def embed_neighbourhood(neighbourhood: Neighbourhood, manifold: ManifoldLike,
                        config: EmbedConfig = EmbedConfig(), timings: Timings | None = None) -> Embedding:
    """Fit the GPLVM over ``neighbourhood`` and compute its distance map."""
    timings = timings or Timings()
    t0 = time.perf_counter()
    latent, dec = fit_gplvm(neighbourhood.faces, config.max_iters)
    t1 = time.perf_counter()
    extent = square_extent(latent, config.margin)
    emb = Embedding(neighbourhood=neighbourhood, latent=latent, extent=extent,
                    distance_map=np.zeros((config.grid, config.grid), np.float32),
                    region_maps=np.zeros((config.grid, config.grid, len(manifold.regions)), np.float32),
                    regions=tuple(manifold.regions), model_version=str(manifold.version), timings=timings,
                    confidence_map=np.zeros((config.grid, config.grid), np.float32),
                    _mean=dec["mean"], _inducing=dec["inducing"], _alpha=dec["alpha"], _variance=dec["variance"],
                    _lengthscale=dec["lengthscale"], _kinv=dec["kinv"])
    u, v = emb.axes()
    uu, vv = np.meshgrid(u, v)  # row i at v[i], column j at u[j]
    cells = np.column_stack([uu.ravel(), vv.ravel()])
    with threadpool_limits(limits=1):
        faces = emb.decode(cells)
        total, per = distances(manifold, faces)
        emb.confidence_map = emb.confidence(cells).reshape(config.grid, config.grid).astype(np.float32)
    emb.distance_map = total.reshape(config.grid, config.grid)
    emb.region_maps = per.reshape(config.grid, config.grid, -1)
    timings.fit, timings.map = t1 - t0, time.perf_counter() - t1
    return emb


def embed(x0: Any, manifold: ManifoldLike, config: EmbedConfig = EmbedConfig(),
          bookmarks: np.ndarray | None = None) -> Embedding:
    """Sample the neighbourhood of face ``x0`` (52,), fit the GPLVM, compute the distance map."""
    timings = Timings()
    t0 = time.perf_counter()
    # The projected samples are the autoencoders' own faces (on the manifold), not the run-time operator's, whose
    # trust region leaves near-natural faces where they are: the map has to reach onto the manifold.
    hood = sample_neighbourhood(check_face(x0, "x0"), manifold.project_raw, size=config.size, bookmarks=bookmarks,
                                tau=config.tau, seed=config.seed, channels=_sampled_channels(manifold))
    timings.sample = time.perf_counter() - t0
    return embed_neighbourhood(hood, manifold, config, timings)


def _sampled_channels(manifold: ManifoldLike) -> np.ndarray | None:
    """The channels of the manifold's projected regions, when it says which they are."""
    indices = getattr(manifold, "region_indices", None)
    if indices is None:
        return None
    return np.unique(np.concatenate([np.asarray(indices(r), dtype=np.intp) for r in manifold.regions]))
