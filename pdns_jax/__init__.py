"""pdns_jax: graph-based design with Pareto Dominated Novelty Search."""

import jax

jax.config.update("jax_enable_x64", True)

from pdns_jax.competition import competition_fitness  # noqa: E402
from pdns_jax.graph import adjacency  # noqa: E402

__version__ = "0.1.0"
__all__ = ["__version__", "adjacency", "competition_fitness"]
