"""fem_jax: a finite-element simulator in JAX on a fixed structured background mesh.

Never imports ``pdns_jax``. Float64 is enabled on import: the simulator needs it.
"""

import jax

jax.config.update("jax_enable_x64", True)

from fem_jax.mesh import StructuredMesh  # noqa: E402

__all__ = ["StructuredMesh"]
