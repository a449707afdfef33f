"""Rig evaluation ms per frame for the whole ICT head (26,719 vertices, 53 shapes), vectorised against the naive
per-shape loop f += w_k (b_k − b0) over dense deltas, in the same run, on the bundled take's frames; and the normals.

    python benchmarks/rig_eval.py [--frames N]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from _timing import best_median_ms  # noqa: E402

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.takes import read_take  # noqa: E402
from onmodel.viewer.rig import Rig, VertexNormals  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    rig = Rig.load()
    frames = read_take(bundled_takes()[0]).weights[: args.frames].astype(np.float32)
    shape_frames = rig.shape_weights(frames)
    dense = np.stack([rig.shape_delta(k) for k in range(rig.n_shapes)])  # (n_shapes, n_vertices, 3)

    def naive(w: np.ndarray) -> np.ndarray:
        out = rig.neutral.copy()
        for k in range(rig.n_shapes):
            out += w[k] * dense[k]
        return out

    out = rig.neutral.copy()

    def vectorised(w: np.ndarray) -> np.ndarray:
        return rig.evaluate_shapes(w, out=out)

    assert np.abs(naive(shape_frames[5]) - vectorised(shape_frames[5])).max() < 1e-4
    t_naive = best_median_ms(naive, shape_frames)
    t_vec = best_median_ms(vectorised, shape_frames)
    normals = VertexNormals(rig.triangles, rig.n_vertices)
    evaluated = [rig.evaluate_shapes(w) for w in shape_frames]
    t_normals = best_median_ms(normals, evaluated)
    print(f"rig: {rig.n_vertices} vertices, {len(rig.triangles)} triangles, {rig.n_shapes} shapes, "
          f"{len(rig.moving)} moving vertices; {len(frames)} frames of {bundled_takes()[0].name}")
    print(f"naive per-shape loop (baseline): {t_naive:8.2f} ms/frame")
    print(f"vectorised (one matmul):          {t_vec:8.2f} ms/frame   ({t_naive / t_vec:.1f}x faster)")
    print(f"normals (sparse incidence):       {t_normals:8.2f} ms/frame")
    print(f"evaluation + normals:             {t_vec + t_normals:8.2f} ms/frame")


if __name__ == "__main__":
    main()
