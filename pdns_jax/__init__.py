"""pdns_jax: graph-based design with Pareto Dominated Novelty Search.

Subpackages, in the order data flows through them: ``design`` (genotype, graph, densities,
outlines, descriptors), ``search`` (PDNS and its parts), ``tasks`` (designs to simulations and
objectives), ``runtime`` (configuration, checkpoints, results, devices), ``analysis`` (what
reads a finished run). The commands: ``python -m pdns_jax.run``, ``.plot``, ``.report``,
``.export``, ``.analyse``.
"""

import os

# XLA:CPU runs the small dense factorisations of the solver through the BLAS numpy loads; a
# multi-threaded BLAS pool oversubscribes the cores XLA already uses (measured 100x slower
# solves under load). Set before numpy is first imported; an explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from pdns_jax import _moved  # noqa: E402
from pdns_jax.design.graph import adjacency  # noqa: E402
from pdns_jax.search.competition import competition_fitness  # noqa: E402

_moved.install()  # the flat layout's module paths, for one release

__version__ = "0.1.0"
__all__ = ["__version__", "adjacency", "competition_fitness"]
