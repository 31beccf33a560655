"""The deformable body's contact boundary on the fixed mesh, derived from its densities.

Staircase boundary: every edge between a solid element (``rho >= threshold``) and a void one
(or the outside of the mesh) is a contact segment. Each segment belongs to its solid element
and its end points are two of that element's nodes, so every contact term of a segment depends
on the 8 DOFs of one element and its Hessian stays in the ``[n_el, 8, 8]`` element form the
solver assembles; and since the element is solid, none of its nodes is eliminated as void.
(An embedded iso-contour would cut through elements of density below the threshold, whose nodes
may be held at zero as void and whose stiffness is near ``e_min``: contact forces would then be
carried by void material. See ``docs/contact.md``.)

Shapes are fixed: ``capacity`` segments with a mask; more boundary edges than that is reported
by ``overflow`` (the simulator then refuses the design) rather than silently dropped.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.mesh import StructuredMesh

__all__ = ["Surface", "staircase_surface"]

# Local node pairs (counter-clockwise element numbering) of the bottom, right, top, left edges:
# the element lies to the left of each directed edge.
_SIDE_NODES = np.array([[0, 1], [1, 2], [2, 3], [3, 0]], np.int32)


class Surface(NamedTuple):
    """Contact segments of one design (leading batch axis under ``vmap``).

    Attributes:
      element: int32 ``[capacity]`` element holding each segment.
      local: int32 ``[capacity, 2]`` local node numbers (0-3) of its end points.
      length: float ``[capacity]`` rest length (mm).
      mask: bool ``[capacity]``, which slots hold a segment.
      count: int32, boundary edges found (may exceed ``capacity``).
      overflow: bool, ``count > capacity``.
    """

    element: jax.Array
    local: jax.Array
    length: jax.Array
    mask: jax.Array
    count: jax.Array
    overflow: jax.Array


def staircase_surface(mesh: StructuredMesh, densities, capacity: int, threshold: float = 0.5):
    """Boundary edges of ``{rho >= threshold}``: ``densities [nely, nelx]`` -> :class:`Surface`."""
    if capacity < 1:
        raise ValueError(f"staircase_surface: capacity must be >= 1, got {capacity}")
    rho = jnp.reshape(densities, mesh.shape)
    solid = rho >= threshold
    pad = jnp.pad(solid, 1, constant_values=False)
    neighbour = jnp.stack([pad[:-2, 1:-1], pad[1:-1, 2:], pad[2:, 1:-1], pad[1:-1, :-2]], -1)
    cand = (solid[..., None] & ~neighbour).reshape(-1)  # [n_el * 4], index = 4 e + side
    count = jnp.sum(cand).astype(jnp.int32)
    (idx,) = jnp.nonzero(cand, size=capacity, fill_value=0)
    side = idx % 4
    lengths = jnp.asarray([mesh.hx, mesh.hy, mesh.hx, mesh.hy], rho.dtype)
    mask = jnp.arange(capacity) < count
    return Surface(
        element=(idx // 4).astype(jnp.int32), local=jnp.asarray(_SIDE_NODES)[side],
        length=jnp.where(mask, lengths[side], 0.0), mask=mask, count=count,
        overflow=count > capacity,
    )
