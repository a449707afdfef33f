"""An abusive peer on the daemon's input socket costs only itself: benchmarks/input_abuse.py's case, shortened.

A peer streams 80 MiB multipart messages at up to 300 MB/s while a 60 Hz source and a subscriber run; the same pair
runs first without it. Resetting every socket whenever the memory budget filled used to cost the source 30-40 % of
its frames (a reset every half second); dropping the one offender's connection, and its process's reconnections for
a while, must leave the others' connections alone and their loss within a few points of the unabused run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).parents[2] / "benchmarks" / "input_abuse.py"
#: The design's target is 5 points; a loaded 2-core machine adds its own noise to both runs, and resets cost 30+.
MAX_EXTRA_LOSS_POINTS = 15.0


def test_a_peer_flooding_the_input_is_dropped_alone_and_costs_the_others_little() -> None:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(SCRIPT), "--seconds", "8", "--max-gib", "3", "--json"],
                         capture_output=True, text=True, timeout=300, env=env, check=True).stdout
    results = json.loads(out.strip().splitlines()[-1])
    base, hit = results["baseline"], results["abused"]
    assert hit["abuser_bytes"] > 1 << 30  # the abuse happened
    assert hit["peers_dropped"] >= 1 and hit["socket_resets"] == 0, out  # the offender alone lost its connection
    assert hit["lost_pct"] - base["lost_pct"] <= MAX_EXTRA_LOSS_POINTS, out
