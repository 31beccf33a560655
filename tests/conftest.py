"""Test-session settings: one BLAS thread per process (numpy/scipy thread pools oversubscribe the
two cores XLA already uses; measured 100x slower small solves under load)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
