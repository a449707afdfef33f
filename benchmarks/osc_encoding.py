"""OSC encoding cost per frame: the daemon's patched packets against python-osc building the same bytes.

    python benchmarks/osc_encoding.py

The VMC bundle (52 ``/VMC/Ext/Blend/Val name value`` messages and ``/VMC/Ext/Blend/Apply``) and the compact
``/onmodel/face`` message (52 + 2 + 2 floats). The baseline is python-osc's builders, run in the same process; the
packets are checked byte for byte equal before timing.
"""

from __future__ import annotations

import time

import numpy as np

from onmodel.daemon.osc_out import FaceEncoder, VmcEncoder, build_face_message, build_vmc_bundle


def per_call_us(fn, n: int) -> tuple[float, float]:
    """(median, p99) microseconds of ``fn()`` over ``n`` calls, after a warm-up."""
    for _ in range(min(n, 100)):
        fn()
    ts = np.empty(n)
    for i in range(n):
        t = time.perf_counter_ns()
        fn()
        ts[i] = time.perf_counter_ns() - t
    return float(np.median(ts) / 1e3), float(np.percentile(ts, 99) / 1e3)


def main() -> None:
    rng = np.random.default_rng(0)
    x = rng.random(52).astype(np.float32)
    d1, d2 = rng.random(2).astype(np.float32), rng.random(2).astype(np.float32)
    vmc, face = VmcEncoder(), FaceEncoder(2)
    assert vmc.encode(x) == build_vmc_bundle(x) and face.encode(x, d1, d2) == build_face_message(x, d1, d2)
    rows = [
        ("VMC bundle (52 Val + Apply)", lambda: build_vmc_bundle(x), lambda: vmc.encode(x), 2_000, 50_000,
         len(vmc.encode(x))),
        ("/onmodel/face (56 floats)", lambda: build_face_message(x, d1, d2), lambda: face.encode(x, d1, d2), 5_000,
         50_000, len(face.encode(x, d1, d2))),
    ]
    print(f"{'packet':<29} {'bytes':>6} {'python-osc p50':>15} {'daemon p50':>11} {'daemon p99':>11} {'speed-up':>9}")
    total = 0.0
    for name, base, ours, n_base, n_ours, size in rows:
        b50, _ = per_call_us(base, n_base)
        o50, o99 = per_call_us(ours, n_ours)
        total += o50
        print(f"{name:<29} {size:>6} {b50:>13.1f}us {o50:>9.2f}us {o99:>9.2f}us {b50 / o50:>8.0f}x")
    print(f"OSC encoding per frame (both packets): {total:.2f} us median")


if __name__ == "__main__":
    main()
