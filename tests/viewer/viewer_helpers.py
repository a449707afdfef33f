"""Shared constants of the viewer tests (a module of its own: ``conftest`` names clash across test folders)."""

from __future__ import annotations

from pathlib import Path


def _ict_dir() -> Path:
    """The raw ICT-FaceKit OBJs in the project's shared data: beside the checkout (as CI lays it), else /work."""
    for shared in (Path(__file__).resolve().parents[3] / "shared", Path("/work/shared")):
        candidate = shared / "data" / "rigs" / "ict-facekit"
        if candidate.is_dir():
            return candidate
    return Path("/work/shared/data/rigs/ict-facekit")


ICT_DIR = _ict_dir()
#: A few targets of different kinds: one-sided, both-sided, jaw (moves teeth), eyes (moves eyeballs).
SUBSET = ("browInnerUp_L", "browInnerUp_R", "eyeBlink_L", "eyeLookOut_R", "jawOpen", "mouthSmile_L")
