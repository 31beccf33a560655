"""pdns_jax: graph-based design with Pareto Dominated Novelty Search."""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
__all__ = ["__version__"]
