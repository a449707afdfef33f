"""The take timeline's server side on a long take: correcting it whole with pins over frame ranges, and what a page
is sent for it, against one projection call on the whole take (the baseline: ``onmodel project`` without pins).

    python benchmarks/take_timeline.py [--frames N] [--fixes K]

The take is the bundled corpus repeated to N frames (default 54,000: 30 minutes at 30 fps). Printed: the baseline
(one ``project_with_distance`` on (N, 52)), ``project_take`` with K fixes of a few pinned channels each plus one
whole-face fix (what ``take.pin`` runs), the summary a page gets (curve, worst frames: ``take.open``'s reply after
the projection), and a chunk of 240 frames (``take.frames``), each best of 3, with the ratio to the baseline.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.projector.cleanup import project_take  # noqa: E402
from onmodel.projector.manifold import Manifold  # noqa: E402
from onmodel.schema import ARKIT_NAMES  # noqa: E402
from onmodel.takes import read_take  # noqa: E402
from onmodel.viewer.studio.timeline import Fix, TakeSession  # noqa: E402


def best_s(fn: Callable[[], Any], repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=54_000)
    parser.add_argument("--fixes", type=int, default=20)
    args = parser.parse_args()
    take = read_take(bundled_takes()[0])
    reps = -(-args.frames // take.n_frames)
    weights = np.tile(take.weights, (reps, 1))[:args.frames]
    take.weights, take.source_values, take.timecodes, take.extra_columns = weights, None, None, {}
    manifold = Manifold.load()
    rng = np.random.default_rng(0)
    fixes = []
    for _ in range(args.fixes):
        first = int(rng.integers(0, args.frames - 200))
        names = rng.choice(ARKIT_NAMES, size=3, replace=False)
        fixes.append(Fix(first, first + int(rng.integers(1, 200)), {str(n): 0.3 for n in names}))
    fixes.append(Fix(100, 160, {n: float(v) for n, v in zip(ARKIT_NAMES, weights[130], strict=True)}))
    session = TakeSession(take, "long take", manifold)

    base = best_s(lambda: manifold.project_with_distance(weights))
    pinned = best_s(lambda: project_take(manifold, weights, session.pins(fixes)))
    session.refix(fixes)
    summary = best_s(lambda: json.dumps(session.summary()))
    chunk = best_s(lambda: json.dumps(session.frames(args.frames // 2, 240)))
    size = len(json.dumps(session.summary()))
    print(f"take of {args.frames} frames, {len(fixes)} fixes ({len(session.pins())} pins); best of 3")
    print(f"  baseline: one projection of the whole take   {1000 * base:8.1f} ms")
    print(f"  project_take with the fixes (take.pin)       {1000 * pinned:8.1f} ms  ({pinned / base:.2f}x baseline)")
    print(f"  summary: curve + worst frames, as JSON       {1000 * summary:8.1f} ms  ({summary / base:.2f}x baseline,"
          f" {size / 1024:.0f} KiB)")
    print(f"  240 frames on demand, as JSON (take.frames)  {1000 * chunk:8.1f} ms  ({chunk / base:.3f}x baseline)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
