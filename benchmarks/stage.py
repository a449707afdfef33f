"""The stage across hosts, from one run: three performers into one engine host, a stranger, a cut cable, a skewed clock.

    sudo .venv/bin/python benchmarks/stage.py [--seconds 10]

Makes the namespace hosts of tests/stage (a stage host running ``onmodel stage``, three performer hosts replaying
takes at 60 Hz, an engine host receiving Live Link, VMC and ZeroMQ; CURVE on every TCP hop), then the same
processes all on one host over loopback as the baseline, and prints:

* every frame of each performer reaching the engine host, and the p99 latency from capture to the engine's ZeroMQ
  subscriber across the hosts against the loopback baseline (the hops add the difference);
* a stranger without trusted keys: handshakes refused, counted by the daemon, messages it got;
* a performer's cable pulled for 5 s: frames the other two lost, and how soon the cut one is back;
* a performer's clock 10 s ahead: frames wrongly dropped, and the latency figures' error (the daemon's clock
  estimate against the true offset; every namespace shares one kernel clock, so the truth is known exactly).

Needs root (network namespaces); says so and stops otherwise.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the stage tests' hosts and recorders

from tests.stage.netns import unavailable  # noqa: E402
from tests.stage.rig import (  # noqa: E402
    FPS,
    HERE,
    PERFORMERS,
    PY,
    Rig,
    engine_frames,
    matched_rows,
    source_counts,
    start_stage,
    takes,
    wait_until,
)


def _play(rig: Rig, name: str, frames: int, extra: dict[str, list[str]] | None = None,
          during: Any = None) -> tuple[dict[str, Any], dict[str, tuple[Path, np.ndarray]], dict[str, dict[str, Any]],
                                       Any]:
    """Every performer plays a take of ``frames`` rows; ``during(rig)`` runs meanwhile. The engine's record, the
    takes, each source's counts, and what ``during`` returned."""
    plays = takes(rig, name, frames)
    before = {p: rig.stats(p) for p in PERFORMERS}
    probe, out = rig.probe(name, idle_s=2.5)
    drivers = [rig.driver(p, plays[p][0], f"{p}-{name}", *(extra or {}).get(p, [])) for p in PERFORMERS]
    result = during(rig) if during is not None else None
    for proc in drivers:
        proc.wait(300)
    probe.wait(300)
    counts = {p: source_counts(rig.stats(p), f"{p}-{name}", before[p]) for p in PERFORMERS}
    return json.loads(out.read_text()), plays, counts, result


def _reached(record: dict[str, Any], takes: dict[str, tuple[Path, np.ndarray]], p: str) -> list[list[Any]]:
    """The engine's ZeroMQ frames of ``p`` that carry one of its take's rows (not easing)."""
    frames = engine_frames(record, p)
    return [f for f, r in zip(frames, matched_rows(frames, takes[p][1]), strict=True) if r >= 0]


def _latency_ms(record: dict[str, Any], takes: dict[str, tuple[Path, np.ndarray]]) -> tuple[float, float]:
    """p50 and p99, capture to the engine's subscriber, over every performer's frames."""
    lat = [(f[0] - f[3]) / 1e6 for p in PERFORMERS for f in _reached(record, takes, p)]
    p50, p99 = np.percentile(lat, [50, 99])
    return float(p50), float(p99)


def three(rig: Rig, frames: int) -> tuple[str, tuple[float, float]]:
    record, takes, counts, _ = _play(rig, "three", frames)
    parts = []
    for p in PERFORMERS:
        c = counts[p]
        parts.append(f"{p} {len(_reached(record, takes, p))}/{c['frames_in']} (+{c['superseded']} merged, "
                     f"{c['lost']} lost, {frames - c['frames_in']} before the handshake)")
    return "; ".join(parts), _latency_ms(record, takes)


def stranger(rig: Rig) -> str:
    before = rig.stats("alice")["curve_refused"]
    proc = rig.hosts.start("stranger", [PY, str(HERE / "stranger.py"), "--input", rig.endpoint("alice", "input"),
                                        "--output", rig.endpoint("alice", "output"), "--server-key",
                                        str(rig.hosts.home("stage") / "config/onmodel/keys/stage.key"),
                                        "--seconds", "3"], stdout=-1)
    out, _ = proc.communicate(timeout=60)
    tried = json.loads(out)
    after = rig.stats("alice")
    return (f"{tried['sent']} frames tried, handshakes refused {tried['refused']} (succeeded {tried['succeeded']}), "
            f"daemon counted {after['curve_refused'] - before}, sources {sorted(after['sources']) or 'none'}, "
            f"messages received {tried['received']}")


def cut(rig: Rig, frames: int) -> str:
    record, takes, counts, (_, t_back) = _play(rig, "cut", frames,
                                               during=lambda rig: rig.pull_cable("alice", "alice-cut", 5.0))
    others = {p: counts[p]["frames_in"] - counts[p]["superseded"] - len(_reached(record, takes, p))
              + counts[p]["lost"] for p in ("bob", "carol")}
    back = [f[0] for f in engine_frames(record, "alice") if f[0] > t_back and f[6]]  # its source again, ramping in
    back_s = (back[0] - t_back) / 1e9 if back else float("inf")
    return f"others lost {others}; alice back {back_s:.2f} s after the cable"


def skew(rig: Rig, frames: int) -> str:
    seen: dict[str, float] = {}

    def watch(rig: Rig) -> None:
        wait_until(lambda: rig.stats("bob")["sources"].get("bob-skew", {}).get("frames_in", 0) >= 2 * FPS, 60,
                   "bob's frames")
        seen["offset_ms"] = rig.stats("bob")["sources"]["bob-skew"]["clock_offset_ms"]

    record, takes, counts, _ = _play(rig, "skew", frames, extra={"bob": ["--clock-offset", "10"]}, during=watch)
    bob = counts["bob"]
    dropped = bob["frames_in"] - bob["superseded"] - len(_reached(record, takes, "bob"))
    bad = rig.stats("bob")["bad_timestamps"]
    return (f"wrongly dropped {dropped}, bad_timestamps {bad}; estimated offset {seen['offset_ms']:.3f} ms: latency "
            f"error {abs(10_000 - seen['offset_ms']):.3f} ms")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="length of each performer's take (default: 10)")
    args = p.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # so the namespaces are removed on the way out
    reason = unavailable()
    if reason:
        print(f"benchmarks/stage.py: skipped: {reason}")
        return 0
    frames = int(args.seconds * FPS)
    rows: list[tuple[str, str, str]] = []
    with tempfile.TemporaryDirectory(prefix="omstage") as tmp:
        lo = start_stage(Path(tmp) / "loopback", loopback=True)
        try:
            _, (p50_lo, p99_lo) = three(lo, frames)
        finally:
            lo.hosts.close()
        rig = start_stage(Path(tmp) / "hosts")
        try:
            reached, (p50, p99) = three(rig, frames)
            rows.append(("three performers -> one engine host, 60 Hz", reached,
                         "every frame reaches the engine"))
            rows.append(("capture -> engine, across hosts / loopback",
                         f"p99 {p99:.2f} / {p99_lo:.2f} ms: added {p99 - p99_lo:+.2f} ms (x{p99 / p99_lo:.2f}); "
                         f"p50 {p50:.2f} / {p50_lo:.2f} ms: added {p50 - p50_lo:+.2f} ms", "p99 added <= 2 ms"))
            rows.append(("stranger without keys", stranger(rig), "refused, counted, nothing decoded"))
            rows.append(("cable pulled 5 s", cut(rig, int(FPS * 11)), "others 0 lost; back <= 1 s"))
            rows.append(("clock 10 s ahead", skew(rig, frames), "0 wrongly dropped; error < 1 ms"))
        finally:
            rig.hosts.close()
    print(f"stage benchmark: {frames} frames per performer per run, {len(PERFORMERS)} performers")
    print("| figure | measured | target |\n|---|---|---|")
    for name, value, target in rows:
        print(f"| {name} | {value} | {target} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
