"""One BLAS/OpenMP thread per process: several runtimes fight over 2 cores otherwise (DESIGN.md, pitfalls)."""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
