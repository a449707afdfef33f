"""Fixtures of the viewer tests: the raw ICT OBJs (when the shared data folder is there) and a small real bundle."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.viewer.viewer_helpers import ICT_DIR, SUBSET

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")



@pytest.fixture(scope="session")
def ict_dir() -> Path:
    if not (ICT_DIR / "generic_neutral_mesh.obj").is_file():
        pytest.skip(f"the raw ICT-FaceKit OBJs ({ICT_DIR}) are not on this machine")
    return ICT_DIR


@pytest.fixture(scope="session")
def subset_bundle(ict_dir: Path) -> dict:
    """Bundle arrays built from the real OBJs, for a subset of the expression targets (and all identities)."""
    from onmodel.viewer.rig_import import build_bundle

    return build_bundle(ict_dir, shapes=SUBSET)
