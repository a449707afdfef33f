"""Projection cost per frame: the numpy run-time path against torch eager, onnxruntime and the bare-matmul floor.

    python benchmarks/projection.py [--model DIR] [--calls N]

The paths compute the same functions of the same model (checked: max abs difference printed): the autoencoders
alone (``project_raw``; torch eager computes this one), and the operator the daemon runs (``project``: the
autoencoders plus the trust region's gate; onnxruntime runs the exported graph of it), and the completion: a frame
with a set channel (a studio slider held over a live face) and a lone channel with nothing said (the guess takes it
as set). Figures are µs per frame, median and p99 over N timed calls, for one frame per call and for a batch of 256
per call (divided by 256). The floor is a bare chain of numpy matmuls with the fused shapes of the model (both
regions block-diagonal, no bias, no activation, no gather): what any numpy implementation of these layers must at
least pay. Targets: the daemon's call (project_with_distance) on one estimated frame <= 20 µs, a completed frame
<= 100 µs; the autoencoders alone <= 1.5x the floor.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.projector.manifold import Manifold  # noqa: E402
from onmodel.schema import INDEX  # noqa: E402
from onmodel.takes import read_take  # noqa: E402

BATCH = 256


def timed(fn: Callable[[], object], calls: int, frames: int) -> tuple[float, float]:
    """(median, p99) µs per frame over ``calls`` timed calls, after a warm-up."""
    for _ in range(max(50, calls // 20)):
        fn()
    samples = np.empty(calls)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i in range(calls):
            t0 = clock()
            fn()
            samples[i] = clock() - t0
    finally:
        gc.enable()
    per_frame = samples / 1000.0 / frames
    return float(np.median(per_frame)), float(np.percentile(per_frame, 99))


def fused_chain(model: Manifold) -> list[np.ndarray]:
    """Matrices with the fused (block-diagonal) shapes of the model's layers: one chain serves all regions."""
    depth = {len(model.layers(r)) for r in model.regions}
    if len(depth) != 1:
        raise SystemExit("the fused floor assumes regions of equal depth")
    shapes = [(sum(model.layers(r)[i][0].shape[0] for r in model.regions),
               sum(model.layers(r)[i][0].shape[1] for r in model.regions)) for i in range(depth.pop())]
    return [np.random.default_rng(i).normal(size=s).astype(np.float32) for i, s in enumerate(shapes)]


def chain(x: np.ndarray, mats: list[np.ndarray]) -> np.ndarray:
    for m in mats:
        x = x @ m
    return x


def chains(xs: list[np.ndarray], mats: list[list[np.ndarray]]) -> None:
    """One bare chain per region (what an unfused implementation must at least pay)."""
    for x, region_mats in zip(xs, mats, strict=True):
        for m in region_mats:
            x = x @ m


def torch_projection(model: Manifold) -> Callable[[np.ndarray], np.ndarray]:
    """The same projection in torch eager (numpy in, numpy out), the way a torch run time would call it."""
    import torch

    torch.set_num_threads(1)
    acts = {"relu": torch.nn.ReLU, "sigmoid": torch.nn.Sigmoid}
    nets, indices = [], []
    for region in model.regions:
        layers: list[torch.nn.Module] = []
        for w, b, act in model.layers(region):
            lin = torch.nn.Linear(w.shape[0], w.shape[1])
            with torch.no_grad():
                lin.weight.copy_(torch.from_numpy(w.T.copy()))
                lin.bias.copy_(torch.from_numpy(b))
            layers += [lin, acts[act]()]
        nets.append(torch.nn.Sequential(*layers).eval())
        indices.append(torch.from_numpy(model.region_indices(region)))

    def project(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            t = torch.from_numpy(x).clamp(0.0, 1.0)
            out = t.clone()
            for net, idx in zip(nets, indices, strict=True):
                out[..., idx] = net(t[..., idx])
            return out.numpy()

    return project


def onnx_projection(model: Manifold) -> Callable[[np.ndarray], np.ndarray] | None:
    try:
        import onnxruntime as ort

        from onmodel.projector.onnx_export import export_onnx
    except ImportError:
        return None
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(model, Path(tmp) / "projection.onnx")
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return lambda x: session.run(["corrected"], {"weights": x})[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="model bundle (default: the bundled one)")
    parser.add_argument("--calls", type=int, default=20000, help="timed calls per single-frame case")
    args = parser.parse_args()

    model = Manifold.load(args.model)
    frames = read_take(bundled_takes()[0]).weights
    x1 = np.ascontiguousarray(frames[1000])
    xb = np.ascontiguousarray(frames[:BATCH])
    fused = fused_chain(model)
    per_region = [[w for w, _, _ in model.layers(r)] for r in model.regions]
    width = fused[0].shape[0]
    f1, fb = x1[:width].copy(), np.ascontiguousarray(xb[:, :width])
    r1 = [x1[model.region_indices(r)].copy() for r in model.regions]
    rb = [np.ascontiguousarray(xb[:, model.region_indices(r)]) for r in model.regions]
    shapes = " -> ".join([str(fused[0].shape[0])] + [str(m.shape[1]) for m in fused])
    dims = ", ".join(f"{r} " + "-".join(str(w.shape[1]) for w, _, _ in model.layers(r)[:-1]) for r in model.regions)
    print(f"model {model.version} ({dims}); fused chain {shapes}; numpy {np.__version__}, "
          f"python {platform.python_version()}, {os.cpu_count()} CPUs, OPENBLAS_NUM_THREADS="
          f"{os.environ['OPENBLAS_NUM_THREADS']}")

    torch_project = torch_projection(model)
    ort_project = onnx_projection(model)
    reference = model.project(xb)
    print(f"agreement with numpy on {BATCH} frames: torch max |diff| "
          f"{np.abs(torch_project(xb) - model.project_raw(xb)).max():.1e}"
          + (f", onnxruntime {np.abs(ort_project(xb) - reference).max():.1e}" if ort_project else ""))

    single_calls, batch_calls = args.calls, max(200, args.calls // 20)
    estimated = np.zeros(52, bool)  # a webcam's frame: every channel estimated
    jaw = np.zeros(52, bool)
    jaw[INDEX["jawOpen"]] = True
    lone1 = np.zeros(52, np.float32)
    lone1[INDEX["jawForward"]] = 0.5
    loneb = np.tile(lone1, (BATCH, 1))
    rows: list[tuple[str, tuple[float, float], tuple[float, float]]] = [
        ("floor: bare matmuls, fused shapes", timed(lambda: chain(f1, fused), single_calls, 1),
         timed(lambda: chain(fb, fused), batch_calls, BATCH)),
        ("bare matmuls, per-region shapes", timed(lambda: chains(r1, per_region), single_calls, 1),
         timed(lambda: chains(rb, per_region), batch_calls, BATCH)),
        ("numpy Manifold.project_raw (P)", timed(lambda: model.project_raw(x1), single_calls, 1),
         timed(lambda: model.project_raw(xb), batch_calls, BATCH)),
        ("numpy Manifold.project", timed(lambda: model.project(x1), single_calls, 1),
         timed(lambda: model.project(xb), batch_calls, BATCH)),
        ("numpy project_with_distance", timed(lambda: model.project_with_distance(x1), single_calls, 1),
         timed(lambda: model.project_with_distance(xb), batch_calls, BATCH)),
        ("project_with_distance, all estimated",
         timed(lambda: model.project_with_distance(x1, set_channels=estimated), single_calls, 1),
         timed(lambda: model.project_with_distance(xb, set_channels=estimated), batch_calls, BATCH)),
        ("project_with_distance, set jawOpen",
         timed(lambda: model.project_with_distance(x1, set_channels=jaw), single_calls, 1),
         timed(lambda: model.project_with_distance(xb, set_channels=jaw), batch_calls, BATCH)),
        ("project_with_distance, lone channel", timed(lambda: model.project_with_distance(lone1), single_calls, 1),
         timed(lambda: model.project_with_distance(loneb), batch_calls, BATCH)),
        ("torch eager (P, same weights)", timed(lambda: torch_project(x1), single_calls // 4, 1),
         timed(lambda: torch_project(xb), batch_calls, BATCH)),
    ]
    if ort_project:
        x1_2d = x1[None].copy()
        rows.append(("onnxruntime (exported graph)", timed(lambda: ort_project(x1_2d), single_calls // 4, 1),
                     timed(lambda: ort_project(xb), batch_calls, BATCH)))

    floor1, floorb = rows[0][1][0], rows[0][2][0]
    print(f"\n{'µs per frame':34s} {'1 frame: median':>15s} {'p99':>8s} {'x floor':>8s}   "
          f"{'256 batch: median':>17s} {'p99':>8s} {'x floor':>8s}")
    for name, (m1, p1), (mb, pb) in rows:
        print(f"{name:34s} {m1:15.2f} {p1:8.2f} {m1 / floor1:8.2f}   {mb:17.3f} {pb:8.3f} {mb / floorb:8.2f}")
    raw1, rawb = rows[2][1][0], rows[2][2][0]
    numpy1, numpyb = rows[3][1][0], rows[3][2][0]
    daemon1, set1, lone = rows[4][1][0], rows[6][1][0], rows[7][1][0]
    torch1, torchb = rows[8][1][0], rows[8][2][0]
    print(f"\ntorch eager / numpy P: {torch1 / raw1:.1f}x (1 frame), {torchb / rawb:.1f}x (batch of {BATCH})")
    if ort_project:
        print(f"onnxruntime / numpy project: {rows[9][1][0] / numpy1:.1f}x (1 frame), {rows[9][2][0] / numpyb:.1f}x "
              f"(batch of {BATCH})")
    print(f"the operator costs {numpy1 / raw1:.2f}x the autoencoders alone (1 frame)")
    print(f"a completed frame costs {set1 / daemon1:.2f}x (set channel) and {lone / daemon1:.2f}x (lone channel) the "
          "daemon's call on an estimated frame")
    frame = max(daemon1, rows[5][1][0])  # unknown intent or all estimated: the daemon's call either way
    print(f"target the daemon's call on one frame <= 20 µs: {'met' if frame <= 20 else 'MISSED'} ({frame:.2f} µs); "
          f"a completed frame <= 100 µs: {'met' if max(set1, lone) <= 100 else 'MISSED'} ({max(set1, lone):.2f} µs); "
          f"P <= 1.5x the fused floor: {'met' if raw1 <= 1.5 * floor1 else 'MISSED'} ({raw1 / floor1:.2f}x); "
          f"P x the per-region bare chains: {raw1 / rows[1][1][0]:.2f}")


if __name__ == "__main__":
    main()
