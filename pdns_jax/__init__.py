"""pdns_jax: graph-based design with Pareto Dominated Novelty Search."""

import os

# XLA:CPU runs the small dense factorisations of the solver through the BLAS numpy loads; a
# multi-threaded BLAS pool oversubscribes the cores XLA already uses (measured 100x slower
# solves under load). Set before numpy is first imported; an explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from pdns_jax.competition import competition_fitness  # noqa: E402
from pdns_jax.graph import adjacency  # noqa: E402

__version__ = "0.1.0"
__all__ = ["__version__", "adjacency", "competition_fitness"]
