"""One BLAS/OpenMP thread per process in the projector tests: several runtimes fight over 2 cores otherwise."""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


import pytest  # noqa: E402

from tests.projector.projector_helpers import write_bundle  # noqa: E402


@pytest.fixture
def bundle_dir(tmp_path):
    """A bundle in the default layout (top 7-4-7, bottom 12-7-12, gaze passed through) with random weights."""
    return write_bundle(tmp_path / "model")
