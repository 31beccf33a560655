"""Graph phenotype: edges inferred from node genes (paper, "Design Representation").

Edge rule (SPEC, canonical): for alive nodes i != j,

    W_ij = (||x_i - x_j|| / L + w_i * w_j) / d_max,   edge (i, j) active  iff  W_ij < 1,

with ``x`` the physical position (genes scaled by the domain's width and height), ``L`` the
domain diagonal, ``w`` the distance multiplier ``w_d`` and ``d_max`` in (0, 1].

Each edge is a straight beam whose thickness is the mean of its end nodes' ``w_th`` times
``th_max``. Components not connected to a boundary-condition node carry no load and are dropped.
All kernels take one design; batch them with ``jax.vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


def _check_d_max(d_max):
    if isinstance(d_max, (int, float)) and not (0.0 < d_max <= 1.0):
        raise ValueError(f"d_max must lie in (0, 1], got {d_max!r}")


def pairwise_distance(xy: jax.Array) -> jax.Array:
    """Euclidean distances ``[n, n]`` between points ``[n, 2]``; zero-safe for gradients."""
    diff = xy[:, None, :] - xy[None, :, :]
    sq = jnp.sum(diff**2, axis=-1)
    safe = jnp.where(sq > 0, sq, 1.0)
    return jnp.where(sq > 0, jnp.sqrt(safe), 0.0)


def edge_weights(nodes: jax.Array, *, d_max, extent=(1.0, 1.0)) -> jax.Array:
    """The edge-rule matrix ``W`` ``[n_max, n_max]`` of one design (see module docstring)."""
    _check_d_max(d_max)
    width, height = extent
    scale = jnp.asarray([width, height], dtype=nodes.dtype)
    dist = pairwise_distance(nodes[:, :2] * scale)
    diagonal = jnp.hypot(width, height)
    w_d = nodes[:, 2]
    return (dist / diagonal + w_d[:, None] * w_d[None, :]) / d_max


def adjacency(nodes: jax.Array, alive: jax.Array, *, d_max, extent=(1.0, 1.0)) -> jax.Array:
    """Active-edge matrix of one design, before pruning of unconnected components.

    Args:
      nodes: float ``[n_max, 4]``, genes ``[x, y, w_d, w_th]`` in [0, 1].
      alive: bool ``[n_max]``.
      d_max: threshold in (0, 1] (a Python float is checked; a traced value is not).
      extent: the domain's ``(width, height)``; physical offsets are ``(dx*width, dy*height)``.

    Returns:
      Symmetric bool ``[n_max, n_max]``, false on the diagonal and for dead nodes.
    """
    if jnp.ndim(nodes) != 2 or jnp.shape(nodes)[1] != 4:
        raise ValueError(f"nodes must have shape [n_max, 4] (one design), got {jnp.shape(nodes)}")
    if jnp.shape(alive) != jnp.shape(nodes)[:1]:
        raise ValueError(f"alive must have shape [{jnp.shape(nodes)[0]}], got {jnp.shape(alive)}")
    n = nodes.shape[0]
    w = edge_weights(jnp.asarray(nodes), d_max=d_max, extent=extent)
    alive = jnp.asarray(alive, dtype=bool)
    both_alive = alive[:, None] & alive[None, :]
    return (w < 1.0) & both_alive & ~jnp.eye(n, dtype=bool)


def reachable(adj: jax.Array, seeds: jax.Array) -> jax.Array:
    """Bool ``[n]``: nodes connected to any seed node through ``adj`` (seeds included)."""
    n = adj.shape[0]
    adj_f = adj.astype(jnp.float32)

    def grow(state):
        reach, _ = state
        new = reach | ((adj_f @ reach.astype(jnp.float32)) > 0)
        return new, jnp.any(new != reach)

    reach, _ = jax.lax.while_loop(lambda s: s[1], grow, (seeds, jnp.asarray(n > 0)))
    return reach


class Graph(NamedTuple):
    """Graph phenotype of one design (all fixed shapes).

    Attributes:
      adjacency: bool ``[n_max, n_max]``, edges of the components kept.
      kept: bool ``[n_max]``, nodes in a component that holds a boundary-condition node
        (all alive nodes when the design space has none).
      thickness: float ``[n_max, n_max]``, beam thickness (mm) of each pair (0 off-edges).
      positions: float ``[n_max, 2]``, physical node positions (mm).
    """

    adjacency: jax.Array
    kept: jax.Array
    thickness: jax.Array
    positions: jax.Array


def edge_thickness(nodes: jax.Array, th_max: float) -> jax.Array:
    """Beam thickness ``[n_max, n_max]`` (mm): mean of the two end nodes' ``w_th`` times th_max."""
    w_th = nodes[:, 3]
    return 0.5 * (w_th[:, None] + w_th[None, :]) * th_max


def decode_graph(nodes: jax.Array, alive: jax.Array, space) -> Graph:
    """Decode one design into its graph phenotype.

    Args:
      nodes: ``[n_max, 4]`` genes; alive: bool ``[n_max]``.
      space: a ``DesignSpace`` (static).
    """
    adj = adjacency(nodes, alive, d_max=space.d_max, extent=space.extent)
    if space.n_fixed:
        kept = reachable(adj, jnp.asarray(space.fixed_mask) & alive)
    else:
        kept = alive
    adj = adj & kept[:, None] & kept[None, :]
    thickness = jnp.where(adj, edge_thickness(nodes, space.th_max), 0.0)
    positions = space.to_physical(nodes[:, :2])
    return Graph(adj, kept, thickness, positions)
