"""Refinement: embed time (sample, fit, map) against neighbourhood size, decode p99, distance-map time.

For each neighbourhood size (10, 30, 60, 120 faces) and several real corpus faces, with the bundled model:

- embed = sample S1/S2/S3 + project, fit the 2D GPy GPLVM (single-threaded BLAS), compute the 64x64 distance map;
- baseline, same run, same samples: a PCA embedding (SVD, linear decode), the cheapest 2D plane there is;
- decode: one latent point -> 52 weights (what a drag asks for at 60 Hz), p50 and p99, against a bare numpy
  ``k @ alpha`` of the same shapes; and through the real service (REQ/REP over ipc) for the round trip;
- distance map: decode 64x64 cells + the projector's distance, against the projector's distance alone on 4096 faces.

Targets: embed <= 0.5 s for 30-60 faces; decode p99 <= 2 ms.

    python benchmarks/refine_embed.py [--faces 5] [--decodes 2000]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from onmodel.bookmarks import BookmarkStore  # noqa: E402
from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.projector.distances import distances  # noqa: E402
from onmodel.projector.manifold import Manifold  # noqa: E402
from onmodel.refine.client import RefineClient  # noqa: E402
from onmodel.refine.embedding import EmbedConfig, embed, pca_init, square_extent  # noqa: E402
from onmodel.refine.sampling import DEFAULT_CHANNELS, TAU, sample_neighbourhood  # noqa: E402
from onmodel.refine.service import RefineService, serve  # noqa: E402
from onmodel.refine.thumbnails import Thumbnailer  # noqa: E402
from onmodel.takes import read_take  # noqa: E402

SIZES = (10, 30, 60, 120)


def corpus_faces(n: int) -> np.ndarray:
    """``n`` real faces with 4-10 active channels, spread over the bundled takes."""
    frames = np.concatenate([read_take(p).weights for p in bundled_takes()])
    active = (frames[:, DEFAULT_CHANNELS] > TAU).sum(axis=1)
    rows = np.flatnonzero((active >= 4) & (active <= 10))
    return frames[rows[np.linspace(0, len(rows) - 1, n).astype(int)]]


def pca_embed(x0: np.ndarray, manifold: Manifold, size: int, seed: int, grid: int = 64) -> float:
    """Seconds for the baseline: same sampling, a PCA plane, the same 64x64 distance map through a linear decode."""
    t0 = time.perf_counter()
    hood = sample_neighbourhood(x0, manifold.project, size=size, seed=seed)
    mean = hood.faces.mean(axis=0)
    _, _, vt = np.linalg.svd(hood.faces - mean, full_matrices=False)
    latent = pca_init(hood.faces)
    scale = (hood.faces - mean) @ vt[:2].T
    ratio = scale.std(axis=0) / np.maximum(latent.std(axis=0), 1e-12)
    u0, u1, v0, v1 = square_extent(latent)
    steps = (np.arange(grid) + 0.5) / grid
    uu, vv = np.meshgrid(u0 + steps * (u1 - u0), v0 + steps * (v1 - v0))
    cells = np.column_stack([uu.ravel(), vv.ravel()]) * ratio
    faces = np.clip(cells @ vt[:2] + mean, 0, 1)
    distances(manifold, faces)
    return time.perf_counter() - t0


def percentiles(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def bench_embed(manifold: Manifold, faces: np.ndarray) -> None:
    print("embed time (sample + fit + 64x64 map), median [max] over faces, GPLVM vs PCA baseline")
    print(f"{'faces':>6} {'sample':>8} {'fit':>8} {'map':>8} {'embed':>8} {'max':>8} {'PCA':>8} {'ratio':>7}")
    for size in SIZES:
        rows, base = [], []
        for i, x0 in enumerate(faces):
            emb = embed(x0, manifold, EmbedConfig(size=size, seed=i))
            t = emb.timings
            rows.append((t.sample, t.fit, t.map, t.total))
            base.append(pca_embed(x0, manifold, size, i))
        med = np.median(np.array(rows), axis=0)
        worst = max(r[3] for r in rows)
        pca = float(np.median(base))
        print(f"{size:>6} {med[0]:>7.3f}s {med[1]:>7.3f}s {med[2]:>7.3f}s {med[3]:>7.3f}s {worst:>7.3f}s "
              f"{pca:>7.4f}s {med[3] / pca:>6.0f}x")


def bench_decode(manifold: Manifold, faces: np.ndarray, n: int) -> None:
    emb = embed(faces[0], manifold, EmbedConfig(size=60))
    u0, u1, v0, v1 = emb.extent
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(u0, u1, n), rng.uniform(v0, v1, n)])
    k = rng.normal(size=(1, len(emb.latent)))
    alpha = rng.normal(size=(len(emb.latent), 52))
    times, floor = [], []
    for p in pts:
        t0 = time.perf_counter()
        emb.decode(p)
        times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        np.clip(k @ alpha, 0, 1)
        floor.append(time.perf_counter() - t0)
    (d50, d99), (f50, f99) = percentiles(times), percentiles(floor)
    print(f"\ndecode one point (60-face embedding, {n} points): p50 {1e6 * d50:.1f} us, p99 {1e6 * d99:.1f} us; "
          f"bare k@alpha floor p50 {1e6 * f50:.1f} us, p99 {1e6 * f99:.1f} us; ratio p99 {d99 / f99:.1f}x "
          f"(target p99 <= 2000 us)")

    u, v = emb.axes()
    uu, vv = np.meshgrid(u, v)
    cells = np.column_stack([uu.ravel(), vv.ravel()])
    map_t, dist_t = [], []
    for _ in range(20):
        t0 = time.perf_counter()
        distances(manifold, emb.decode(cells))
        map_t.append(time.perf_counter() - t0)
        grid_faces = emb.decode(cells)
        t0 = time.perf_counter()
        distances(manifold, grid_faces)
        dist_t.append(time.perf_counter() - t0)
    m, d = float(np.median(map_t)), float(np.median(dist_t))
    print(f"distance map 64x64 (decode + distance), 60-face embedding: median {1e3 * m:.2f} ms; the projector's "
          f"distance alone on the 4096 faces {1e3 * d:.2f} ms; ratio {m / d:.1f}x")


def bench_service(manifold: Manifold, faces: np.ndarray, n: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        store = BookmarkStore(Path(tmp) / "b.sqlite")
        service = RefineService(manifold, store, thumbnailer=Thumbnailer(use_renderer=False))
        endpoint = f"ipc://{tmp}/refine"
        stop, ready = threading.Event(), threading.Event()
        thread = threading.Thread(target=serve, args=(service, endpoint, stop), kwargs={"ready": lambda _: ready.set()})
        thread.start()
        ready.wait(30)
        try:
            with RefineClient(endpoint) as client:
                t0 = time.perf_counter()
                e = client.embed(faces[1], size=30)
                t_embed = time.perf_counter() - t0
                u0, u1, v0, v1 = e["extent"]
                rng = np.random.default_rng(1)
                times, pings = [], []
                for _ in range(n):
                    p = [float(rng.uniform(u0, u1)), float(rng.uniform(v0, v1))]
                    t0 = time.perf_counter()
                    client.decode(e["embedding"], p)
                    times.append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    client.ping()
                    pings.append(time.perf_counter() - t0)
        finally:
            stop.set()
            thread.join()
            store.close()
    (d50, d99), (p50, p99) = percentiles(times), percentiles(pings)
    print(f"\nservice over ipc: embed request (30 faces, with the map in the reply) {t_embed:.3f} s; decode round "
          f"trip p50 {1e3 * d50:.2f} ms, p99 {1e3 * d99:.2f} ms; ping round trip p50 {1e3 * p50:.2f} ms, "
          f"p99 {1e3 * p99:.2f} ms; decode/ping p99 ratio {d99 / p99:.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", type=int, default=5, help="corpus faces per neighbourhood size (default: 5)")
    ap.add_argument("--decodes", type=int, default=2000, help="decode calls timed (default: 2000)")
    args = ap.parse_args()
    manifold = Manifold.load()
    faces = corpus_faces(max(args.faces, 2))
    import GPy  # noqa: F401 - imported before timing: it takes seconds, once per process

    embed(faces[0], manifold, EmbedConfig(size=10))  # warm-up
    print(f"model {manifold.version}; {len(faces)} corpus faces per size; BLAS threads 1\n")
    bench_embed(manifold, faces)
    bench_decode(manifold, faces, args.decodes)
    bench_service(manifold, faces, min(args.decodes, 500))


if __name__ == "__main__":
    main()
