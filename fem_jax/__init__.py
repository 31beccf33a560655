"""fem_jax: a finite-element simulator in JAX on a fixed structured background mesh.

Never imports ``pdns_jax``. Float64 is enabled on import: the simulator needs it.
"""

import os

# XLA:CPU runs the small dense factorisations of the solver through the BLAS numpy loads; a
# multi-threaded BLAS pool oversubscribes the cores XLA already uses (measured 100x slower
# solves under load). Set before numpy is first imported; an explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from fem_jax.mesh import StructuredMesh  # noqa: E402

__all__ = ["StructuredMesh"]
