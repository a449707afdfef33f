"""Encoding cost per frame of every engine protocol the daemon speaks, against two baselines in the same run.

    python benchmarks/osc_encoding.py

Packets: the blendshape-only VMC bundle (52 ``/VMC/Ext/Blend/Val`` + ``Apply``, what the daemon sent before VMC
was complete: the baseline of the ratios), the full VMC frame (``OK``, ``T``, root, the head and eye bones, the
52 values and ``Apply``, split into datagrams under the MTU: bytes are their sum), the Live Link Face packet
(Unreal), and ``/onmodel/face``. Each patched encoder is also timed against python-osc building the same bytes
(checked byte for byte equal first).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from onmodel.daemon.livelink import LiveLinkEncoder
from onmodel.daemon.osc_out import FaceEncoder, build_face_message
from onmodel.daemon.vmc import VMC_APPLY, VMC_VAL, PatchedBundle, VmcEncoder, blendshape_names, build_vmc_bundles
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES


def per_call_us(fn: Callable[[], object], n: int) -> tuple[float, float]:
    """(median, p99) microseconds of ``fn()`` over ``n`` calls, after a warm-up."""
    for _ in range(min(n, 100)):
        fn()
    ts = np.empty(n)
    for i in range(n):
        t = time.perf_counter_ns()
        fn()
        ts[i] = time.perf_counter_ns() - t
    return float(np.median(ts) / 1e3), float(np.percentile(ts, 99) / 1e3)


def blendshape_messages(values: np.ndarray) -> list[OscMessageBuilder]:
    msgs = []
    for name, value in zip(ARKIT_NAMES, values.tolist(), strict=True):
        msg = OscMessageBuilder(VMC_VAL)
        msg.add_arg(name, "s")
        msg.add_arg(float(value), "f")
        msgs.append(msg)
    return [*msgs, OscMessageBuilder(VMC_APPLY)]


def blendshape_only_reference(values: np.ndarray) -> bytes:
    bundle = OscBundleBuilder(IMMEDIATELY)
    for msg in blendshape_messages(values):
        bundle.add_content(msg.build())
    return bundle.build().dgram


def blendshape_only(values: np.ndarray) -> Callable[[], bytes]:
    """The blendshape-only VMC bundle, patched in place as the daemon did before the full bundle."""
    bundle = PatchedBundle(blendshape_messages(np.zeros(len(ARKIT_NAMES))))

    def encode() -> bytes:
        bundle.floats[:] = values
        return bundle.encode()
    return encode


def main() -> None:
    rng = np.random.default_rng(0)
    x = rng.random(52).astype(np.float32)
    d1, d2 = rng.random(2).astype(np.float32), rng.random(2).astype(np.float32)
    pose = Pose.from_euler((0.3, -0.1, 0.05), (0.1, 0.05, 0.0), (0.1, 0.05, 0.0))
    names = blendshape_names("perfectsync")
    vmc, face, livelink = VmcEncoder(names), FaceEncoder(2), LiveLinkEncoder("onmodel")
    t_ns = time.time_ns()
    base = blendshape_only(x)
    assert vmc.encode(x, pose, 1.5) == build_vmc_bundles(x, names, pose, 1.5)
    assert face.encode(x, d1, d2) == build_face_message(x, d1, d2)
    assert base() == blendshape_only_reference(x)
    rows: list[tuple[str, Callable[[], object] | None, Callable[[], object], int]] = [
        ("VMC blendshapes only (baseline)", lambda: blendshape_only_reference(x), base, len(base())),
        ("VMC full, with pose", lambda: build_vmc_bundles(x, names, pose, 1.5), lambda: vmc.encode(x, pose, 1.5),
         sum(map(len, vmc.encode(x, pose, 1.5)))),
        ("VMC full, no pose", lambda: build_vmc_bundles(x, names, None, 1.5), lambda: vmc.encode(x, None, 1.5),
         sum(map(len, vmc.encode(x, None, 1.5)))),
        ("Live Link Face, with pose", None, lambda: livelink.encode(x, pose, t_ns),
         len(livelink.encode(x, pose, t_ns))),
        ("/onmodel/face (56 floats)", lambda: build_face_message(x, d1, d2), lambda: face.encode(x, d1, d2),
         len(face.encode(x, d1, d2))),
    ]
    print(f"{'packet':<32} {'bytes':>6} {'python-osc p50':>15} {'ours p50':>9} {'ours p99':>9} {'vs baseline':>12}")
    baseline = per_call_us(base, 50_000)[0]
    for name, reference, ours, size in rows:
        o50, o99 = per_call_us(ours, 50_000)
        ref = f"{per_call_us(reference, 2_000)[0]:>13.1f}us" if reference is not None else f"{'-':>15}"
        print(f"{name:<32} {size:>6} {ref} {o50:>7.2f}us {o99:>7.2f}us {o50 / baseline:>11.2f}x")
    print(f"baseline (blendshape-only VMC) {baseline:.2f} us median per frame")


if __name__ == "__main__":
    main()
