"""Suite-wide settings: one BLAS/OpenMP thread per process (the runtimes fight over 2 cores otherwise)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


@pytest.fixture(scope="session")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """onmodel's wheel, built from a clone of the checkout (so the build leaves nothing behind in it)."""
    out = tmp_path_factory.mktemp("wheel")
    build = tmp_path_factory.mktemp("build")
    repo = Path(__file__).resolve().parents[1]
    subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(repo), str(build / "src")], check=True)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(out), str(build / "src")], check=True)
    (found,) = out.glob("onmodel-*.whl")
    return found
