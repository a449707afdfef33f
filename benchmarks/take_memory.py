"""Memory of reading a long take: ``read_take``'s peak and what it keeps, against the file's own size (the baseline:
its bytes read whole), and three studio loads at once (``TakeReads``, each keeping only the take's frame count, as
``load_take`` keeps one row) against one read.

    python benchmarks/take_memory.py [--mib N]

The take is the bundled Live Link Face take's rows repeated to N MiB (default 50). Each figure comes from a fresh
process (its VmHWM, the peak resident size, less its size before the read), so one read's peak never hides another's.
Printed per case: peak growth and growth kept after the take is dropped, in MiB, their ratio to the file's size,
and seconds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the long takes the tests build

from tests.projector.projector_helpers import long_take  # noqa: E402

_CHILD = r"""
import asyncio, gc, json, sys, time
from pathlib import Path
from onmodel.memory import rss_bytes
from onmodel.takes import read_take
from onmodel.viewer.studio.take_reads import TakeReads

case, path = sys.argv[1], Path(sys.argv[2])

async def three():
    reads = TakeReads()

    async def load():  # as load_take: the take's size is kept, the take let go
        return (await reads.read(path)).n_frames

    return await asyncio.gather(*(load() for _ in range(3)))

before = rss_bytes()
t0 = time.perf_counter()
held = {"bytes": lambda: path.read_bytes(), "read_take": lambda: read_take(path),
        "three_loads": lambda: asyncio.run(three())}[case]()
seconds = time.perf_counter() - t0
del held
gc.collect()
kept = rss_bytes() - before
peak = next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM")) * 1024 - before
print(json.dumps({"peak_mib": peak / 2**20, "kept_mib": kept / 2**20, "seconds": seconds}))
"""


def measure(case: str, path: Path) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", _CHILD, case, str(path)], capture_output=True, text=True,
                         timeout=1800, check=True)
    return json.loads(out.stdout)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mib", type=float, default=50.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = long_take(Path(tmp) / "long.csv", int(args.mib * (1 << 20)))
        size = path.stat().st_size / (1 << 20)
        print(f"take: {size:.1f} MiB")
        results = {case: measure(case, path) for case in ("bytes", "read_take", "three_loads")}
    for case, r in results.items():
        print(f"{case:12s} peak {r['peak_mib']:7.1f} MiB ({r['peak_mib'] / size:4.2f}x the file)  "
              f"kept {r['kept_mib']:6.1f} MiB ({r['kept_mib'] / size:4.2f}x)  {r['seconds']:6.2f} s")
    ratio = results["three_loads"]["peak_mib"] / results["read_take"]["peak_mib"]
    print(f"three studio loads at once / one read: peak x{ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
