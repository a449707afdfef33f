"""Suite-wide settings: one BLAS/OpenMP thread per process (the runtimes fight over 2 cores otherwise)."""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
