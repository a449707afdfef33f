"""Shared constants of the viewer tests (a module of its own: ``conftest`` names clash across test folders)."""

from __future__ import annotations

from pathlib import Path

ICT_DIR = Path("/work/shared/data/rigs/ict-facekit")
#: A few targets of different kinds: one-sided, both-sided, jaw (moves teeth), eyes (moves eyeballs).
SUBSET = ("browInnerUp_L", "browInnerUp_R", "eyeBlink_L", "eyeLookOut_R", "jawOpen", "mouthSmile_L")
