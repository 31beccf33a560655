"""Test-session settings. One BLAS thread, as the packages set it, but before any test module
imports numpy first (see ``pdns_jax/__init__.py``)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
