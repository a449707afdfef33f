"""Pinned mode per frame: the run time's completion passes against the latent Levenberg–Marquardt solver it replaced.

    python benchmarks/pinned.py [--model DIR] [--frames N]

Both solve the same task on held-out frames of the bundled corpus with the same pins: keep the pinned channels
exactly and move the rest of their region onto a natural face that agrees. The baseline is the previous run time's
solver, kept here only to be measured against: Levenberg–Marquardt on ``Σ w (decode(z) − target)²`` in the region's
latent space (pins weighted 100, 20 iterations at most, the decoder's exact Jacobian), started at encode(target).
Printed per pin set: median and p99 ms per frame (one frame per call, as the daemon calls it), the ratio, whether the
pins are kept exactly, and the pinned region's mean distance to the manifold after each (lower: more natural), with
the input's (pins written in) for reference, and the same frames with the pinned channels marked as set
(``set_channels``: the same completion, told rather than pinned). Target: <= 0.1 ms per frame median, pins kept
exactly.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.projector.evaluate import held_out  # noqa: E402
from onmodel.projector.manifold import Manifold  # noqa: E402
from onmodel.schema import INDEX  # noqa: E402

PIN_SETS = ({"jawOpen": 0.6}, {"mouthSmileLeft": 0.7, "mouthSmileRight": 0.7}, {"eyeBlinkLeft": 1.0},
            {"browInnerUp": 0.8, "jawOpen": 0.3})
PIN_WEIGHT, ITERATIONS = 100.0, 20


def _sigmoid(a: np.ndarray) -> np.ndarray:
    return 0.5 + 0.5 * np.tanh(0.5 * a)


def latent_fit(layers: list[tuple[np.ndarray, np.ndarray, str]], encoder_layers: int, target: np.ndarray,
               pinned: np.ndarray) -> np.ndarray:
    """The baseline: decode(z*) (m,) for one region's target (m,), pinned local indices weighted PIN_WEIGHT."""
    enc = [(w.astype(np.float64), b.astype(np.float64)) for w, b, _ in layers[:encoder_layers]]
    dec = [(w.astype(np.float64), b.astype(np.float64)) for w, b, _ in layers[encoder_layers:]]
    t = target.astype(np.float64)
    weight = np.ones(len(t))
    weight[pinned] = PIN_WEIGHT
    z = t
    for w, b in enc:
        z = np.maximum(z @ w + b, 0.0)

    def decode(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, jac = z, np.eye(len(z))
        for i, (w, b) in enumerate(dec):
            pre = h @ w + b
            jac = jac @ w
            if i == len(dec) - 1:
                h = _sigmoid(pre)
                jac = jac * (h * (1.0 - h))
            else:
                h = np.maximum(pre, 0.0)
                jac = jac * (pre > 0)
        return h, jac

    y, jac = decode(z)
    loss, lam = float(((y - t) ** 2 * weight).sum()), 0.1
    for _ in range(ITERATIONS):
        jw = jac * weight
        a, g = jw @ jac.T, jw @ (y - t)
        free = (z > 0.0) | (g <= 0.0)
        a = a * np.outer(free, free) + np.diag(~free)
        g = g * free
        a[np.diag_indices_from(a)] = a.diagonal() * (1.0 + lam) + 1e-9
        z_new = np.maximum(z - np.linalg.solve(a, g), 0.0)
        y_new, jac_new = decode(z_new)
        loss_new = float(((y_new - t) ** 2 * weight).sum())
        if loss_new < loss:
            settled = loss - loss_new <= 1e-4 * (1.0 + loss)
            z, y, jac, loss, lam = z_new, y_new, jac_new, loss_new, lam * 0.3
            if settled:
                break
        else:
            lam *= 10.0
            if lam > 1e6:
                break
    return y.astype(np.float32)


def baseline(model: Manifold, x: np.ndarray, pins: dict[str, float]) -> np.ndarray:
    """The previous pinned mode on one frame: project, refit the regions holding pins, write the pins back."""
    target = np.clip(x, 0.0, 1.0).astype(np.float32)
    index = [INDEX[n] for n in pins]
    target[index] = list(pins.values())
    out = model.project_raw(target)
    for region in model.regions:
        idx = model.region_indices(region)
        local = np.flatnonzero(np.isin(idx, index))
        if local.size:
            layers = model.layers(region)
            encoder_layers = int(next(r for r in model.manifest["regions"] if r["name"] == region)["encoder_layers"])
            out[idx] = latent_fit(layers, encoder_layers, target[idx], local)
    out[index] = list(pins.values())
    return out


def per_frame_ms(fn, frames: np.ndarray) -> tuple[float, float]:
    times = []
    for x in frames:
        t0 = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1000
    return float(np.median(ms)), float(np.percentile(ms, 99))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="model bundle (default: the bundled one)")
    parser.add_argument("--frames", type=int, default=300, help="held-out frames timed per pin set")
    args = parser.parse_args()
    model = Manifold.load(args.model)
    frames = held_out(model.manifest, bundled_takes()).frames
    frames = frames[np.linspace(0, len(frames) - 1, args.frames).astype(int)]
    print(f"model {model.version}; {len(frames)} held-out frames per pin set, one frame per call")
    print(f"{'pins':44s} {'new ms':>7s} {'p99':>6s} {'old ms':>7s} {'p99':>6s} {'old/new':>7s} {'exact':>5s}  "
          f"{'distance: input':>15s} {'new':>6s} {'old':>6s} {'set ms':>7s}")
    medians = []
    for pins in PIN_SETS:
        new_t = per_frame_ms(lambda x, p=pins: model.project(x, pins=p), frames)
        held = np.zeros(52, bool)
        held[[INDEX[n] for n in pins]] = True
        set_t = per_frame_ms(lambda x, h=held: model.project(x, set_channels=h), frames)
        old_t = per_frame_ms(lambda x, p=pins: baseline(model, x, p), frames)
        new = model.project(frames, pins=pins)
        old = np.stack([baseline(model, x, pins) for x in frames])
        exact = all(np.all(new[:, INDEX[n]] == np.float32(v)) for n, v in pins.items())
        region = next(j for j, r in enumerate(model.regions) if INDEX[next(iter(pins))] in model.region_indices(r))
        raw = np.clip(frames, 0, 1)
        for n, v in pins.items():
            raw[:, INDEX[n]] = v
        d = [float(model.distance(f)[:, region].mean()) for f in (raw, new, old)]
        label = ", ".join(f"{n} {v}" for n, v in pins.items())
        print(f"{label:44s} {new_t[0]:7.3f} {new_t[1]:6.3f} {old_t[0]:7.3f} {old_t[1]:6.3f} "
              f"{old_t[0] / new_t[0]:7.1f} {'yes' if exact else 'NO':>5s}  {d[0]:15.3f} {d[1]:6.3f} {d[2]:6.3f} "
              f"{set_t[0]:7.3f}")
        medians.append(new_t[0])
    worst = max(medians)
    print(f"target <= 0.1 ms per frame median: {'met' if worst <= 0.1 else 'MISSED'} (worst pin set {worst:.3f} ms)")


if __name__ == "__main__":
    main()
