"""Genotype: a population of graph designs as one fixed-shape pytree.

A design has up to ``n_max`` nodes, each ``[x, y, w_d, w_th]`` in [0, 1] (paper, "Design
Representation": position, distance multiplier, edge-width multiplier). A boolean mask says which
nodes are alive, so the node count can change while every population has the same array shapes.

Boundary-condition nodes (given by the task, e.g. the fixed and the sliding node of a finger)
occupy rows ``0 .. n_fixed - 1`` of every design: always alive, never changed by any operator.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

N_GENES = 4  # x, y, w_d, w_th


class Population(NamedTuple):
    """A population of ``P`` designs.

    Attributes:
      nodes: float ``[P, n_max, 4]``, genes ``[x, y, w_d, w_th]`` in [0, 1].
      alive: bool ``[P, n_max]``, which nodes exist.
    """

    nodes: jax.Array
    alive: jax.Array


@dataclasses.dataclass(frozen=True)
class DesignSpace:
    """Static description of the graph design space (hashable: close over it in ``jit``).

    Attributes:
      n_max: maximum number of nodes per design (fixed nodes included).
      bounds: ``(xmin, xmax, ymin, ymax)`` of the design domain (mm); genes map to it linearly.
      d_max: edge-rule threshold in (0, 1] (fraction of the domain diagonal, SPEC edge rule).
      th_max: maximum beam thickness (mm); a beam is ``w_th * th_max`` thick.
      fixed_genes: ``((x, y, w_d, w_th), ...)`` genes of the boundary-condition nodes, in [0, 1].
    """

    n_max: int
    bounds: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)
    d_max: float = 0.3
    th_max: float = 0.1
    fixed_genes: tuple[tuple[float, float, float, float], ...] = ()

    def __post_init__(self):
        if not isinstance(self.n_max, (int, np.integer)) or self.n_max < 2:
            raise ValueError(f"DesignSpace: n_max must be an integer >= 2, got {self.n_max!r}")
        xmin, xmax, ymin, ymax = (float(b) for b in self.bounds)
        if not (np.isfinite([xmin, xmax, ymin, ymax]).all() and xmax > xmin and ymax > ymin):
            raise ValueError(
                f"DesignSpace: bounds must be (xmin<xmax, ymin<ymax), got {self.bounds}"
            )
        if not (0.0 < self.d_max <= 1.0):
            raise ValueError(f"DesignSpace: d_max must lie in (0, 1], got {self.d_max!r}")
        if not (np.isfinite(self.th_max) and self.th_max > 0):
            raise ValueError(f"DesignSpace: th_max must be > 0 (mm), got {self.th_max!r}")
        fixed = np.asarray(self.fixed_genes, dtype=float).reshape(-1, N_GENES)
        if fixed.shape[0] >= self.n_max:
            raise ValueError(
                f"DesignSpace: {fixed.shape[0]} fixed nodes leave no free node "
                f"with n_max={self.n_max}"
            )
        if fixed.size and not ((fixed >= 0).all() and (fixed <= 1).all()):
            raise ValueError(f"DesignSpace: fixed_genes must lie in [0, 1], got {self.fixed_genes}")

    @classmethod
    def with_fixed_points(cls, n_max, bounds, points_mm, *, w_d=0.5, w_th=0.5, **kwargs):
        """Build a space whose fixed nodes sit at physical ``points_mm`` ``[(x, y), ...]`` (mm)."""
        xmin, xmax, ymin, ymax = bounds
        genes = []
        for x, y in points_mm:
            gx, gy = (x - xmin) / (xmax - xmin), (y - ymin) / (ymax - ymin)
            if not (0 <= gx <= 1 and 0 <= gy <= 1):
                raise ValueError(f"fixed point ({x}, {y}) lies outside bounds {bounds}")
            genes.append((float(gx), float(gy), float(w_d), float(w_th)))
        return cls(n_max=n_max, bounds=tuple(bounds), fixed_genes=tuple(genes), **kwargs)

    @property
    def n_fixed(self) -> int:
        return len(self.fixed_genes)

    @property
    def extent(self) -> tuple[float, float]:
        """``(width, height)`` of the design domain (mm)."""
        xmin, xmax, ymin, ymax = self.bounds
        return (xmax - xmin, ymax - ymin)

    @property
    def fixed_mask(self) -> np.ndarray:
        """Bool ``[n_max]``: rows holding boundary-condition nodes."""
        return np.arange(self.n_max) < self.n_fixed

    def fixed_array(self) -> np.ndarray:
        """Float64 ``[n_fixed, 4]`` genes of the fixed nodes."""
        return np.asarray(self.fixed_genes, dtype=np.float64).reshape(-1, N_GENES)

    def to_physical(self, xy: jax.Array) -> jax.Array:
        """Map gene coordinates ``[..., 2]`` in [0, 1] to mm."""
        xmin, xmax, ymin, ymax = self.bounds
        return jnp.asarray([xmin, ymin]) + xy * jnp.asarray([xmax - xmin, ymax - ymin])


def _check_sizes(space: DesignSpace, pop_size, n_alive) -> None:
    n_free = space.n_max - space.n_fixed
    if not (isinstance(pop_size, (int, np.integer)) and pop_size >= 1):
        raise ValueError(f"pop_size must be an integer >= 1, got {pop_size!r}")
    if not (isinstance(n_alive, (int, np.integer)) and 1 <= n_alive <= n_free):
        raise ValueError(f"n_alive must be an integer in [1, {n_free}], got {n_alive!r}")


def random_population(
    key: jax.Array, space: DesignSpace, pop_size: int, n_alive: int
) -> Population:
    """``pop_size`` random designs with ``n_alive`` free alive nodes each (plus the fixed ones).

    Free genes are uniform in [0, 1]; the alive free nodes occupy randomly chosen free rows.
    """
    _check_sizes(space, pop_size, n_alive)
    n_free = space.n_max - space.n_fixed
    k_genes, k_rows = jax.random.split(key)
    nodes = jax.random.uniform(k_genes, (pop_size, space.n_max, N_GENES), dtype=jnp.float64)
    scores = jax.random.uniform(k_rows, (pop_size, n_free))
    rank = jnp.argsort(jnp.argsort(scores, axis=1), axis=1)
    alive_free = rank < n_alive
    alive = jnp.concatenate([jnp.ones((pop_size, space.n_fixed), bool), alive_free], axis=1)
    return enforce_fixed(Population(nodes, alive), space)


def chain_population(
    key: jax.Array, space: DesignSpace, pop_size: int, n_alive: int, n_chains: int = 3
) -> Population:
    """``pop_size`` designs whose ``n_alive`` free alive nodes lie along ``n_chains`` chains,
    each from one boundary-condition node through a random waypoint to another (a bent path;
    nodes placed by :func:`path_population`). The waypoint is off the straight line by at most
    what keeps ``delta <= d_max L / 2``, so a chain of ``c`` nodes links its two ends whenever
    they are less than ``(c + 1) d_max L / 2`` apart (``L`` the domain diagonal). Needs at
    least two boundary-condition nodes.
    """
    if space.n_fixed < 2:
        raise ValueError(f"chain initialisation needs >= 2 boundary-condition nodes, got "
                         f"{space.n_fixed}")
    if not (isinstance(n_chains, (int, np.integer)) and n_chains >= 1):
        raise ValueError(f"n_chains must be an integer >= 1, got {n_chains!r}")
    _check_sizes(space, pop_size, n_alive)
    per_chain = np.bincount(np.arange(n_alive) % n_chains, minlength=n_chains)
    fixed = jnp.asarray(space.fixed_array()[:, :2])
    n_fixed = space.n_fixed
    xmin, xmax, ymin, ymax = space.bounds
    extent = jnp.asarray([xmax - xmin, ymax - ymin])
    diagonal = float(np.hypot(xmax - xmin, ymax - ymin))

    def one(k):
        k_ends, k_way, _, _ = jax.random.split(k, 4)
        a = jax.random.randint(k_ends, (n_chains,), 0, n_fixed)
        b = (a + jax.random.randint(jax.random.fold_in(k_ends, 1), (n_chains,), 1, n_fixed)) \
            % n_fixed
        pa, pb = fixed[a] * extent, fixed[b] * extent  # mm from the domain's corner
        span = jnp.linalg.norm(pb - pa, axis=-1)
        reach = (per_chain + 1) * 0.5 * space.d_max * diagonal  # longest path that links
        offset = jnp.sqrt(jnp.maximum((0.5 * reach) ** 2 - (0.5 * span) ** 2, 0.0))
        along = (pb - pa) / jnp.maximum(span, 1e-12)[:, None]
        side = jnp.stack([-along[:, 1], along[:, 0]], axis=-1)
        h = offset * jax.random.uniform(k_way, (n_chains,), jnp.float64, -1.0, 1.0)
        way = jnp.clip((0.5 * (pa + pb) + h[:, None] * side) / extent, 0.0, 1.0)
        return jnp.stack([a, b], axis=-1), way[:, None, :]

    ends, ways = jax.vmap(one)(_design_keys(key, pop_size))
    return path_population(key, space, ends, ways, n_alive)


def _design_keys(key, pop_size):
    return jax.random.split(jax.random.fold_in(key, 7), pop_size)


def path_population(key: jax.Array, space: DesignSpace, ends, ways, n_alive: int) -> Population:
    """Designs whose ``n_alive`` free alive nodes lie along given paths between
    boundary-condition nodes.

    Args:
      key: PRNG key (the jitter, the thickness weights and the dead rows).
      space: the design space (at least the boundary-condition nodes ``ends`` names).
      ends: int ``[P, C, 2]``, the boundary-condition nodes (rows ``0 .. n_fixed-1``) each of
        a design's ``C`` chains runs between.
      ways: ``[P, C, K, 2]`` each chain's waypoints in gene coordinates ([0, 1]^2 of the
        bounds), in order; ``K = 0`` gives straight chains.
      n_alive: alive free nodes per design; node ``i`` lies on chain ``i % C``.

    Nodes are evenly spaced along each chain's polyline (spacing ``delta`` in mm) with a small
    jitter. Distance weights ``w_d = sqrt(d_max - 1.5 delta / L)`` (``L`` the domain diagonal)
    put consecutive nodes of a chain below the edge rule's threshold by ``delta / 2L`` and the
    next but one above it by as much, so a chain links as a chain, not as a dense mesh (a
    chain's end nodes get ``(d_max - 1.5 delta / L) / w_end`` with ``w_end`` the boundary
    node's weight, the same margin towards it; they may then also reach the next but one
    node); thickness weights in [0.3, 0.8] (no chain starts with a hair-thin link). A chain
    links its ends whenever ``delta <= d_max L / 2``. The dead free rows are uniform like
    :func:`random_population`'s.
    """
    ends, ways = jnp.asarray(ends), jnp.asarray(ways, jnp.float64)
    if ends.ndim != 3 or ends.shape[2] != 2 or ways.ndim != 4 or ways.shape[:2] != ends.shape[:2] \
            or ways.shape[3] != 2:
        raise ValueError(f"ends must be [P, C, 2] and ways [P, C, K, 2], got {ends.shape} and "
                         f"{ways.shape}")
    pop_size, n_chains = ends.shape[:2]
    _check_sizes(space, pop_size, n_alive)
    if not ((np.asarray(ends) >= 0) & (np.asarray(ends) < space.n_fixed)).all():
        raise ValueError(f"ends must name boundary-condition nodes, rows 0 .. "
                         f"{space.n_fixed - 1}")
    n_fixed = space.n_fixed
    base = random_population(key, space, pop_size, n_alive)
    chain = np.arange(n_alive) % n_chains  # static: node i lies on chain i % n_chains
    rank = np.arange(n_alive) // n_chains
    count = np.bincount(chain, minlength=n_chains)[chain]
    s = jnp.asarray((rank + 1) / (count + 1))  # arc-length fraction along its chain
    fixed = jnp.asarray(space.fixed_array()[:, :2])
    fixed_w = jnp.asarray(space.fixed_array()[:, 2])
    end = jnp.asarray((rank == 0) | (rank == count - 1))
    xmin, xmax, ymin, ymax = space.bounds
    extent = jnp.asarray([xmax - xmin, ymax - ymin])
    diagonal = float(np.hypot(xmax - xmin, ymax - ymin))

    def one(k, ab, way):
        _, _, k_jit, k_w = jax.random.split(k, 4)
        a, b = ab[:, 0], ab[:, 1]
        points = jnp.concatenate([fixed[a][:, None], way, fixed[b][:, None]], axis=1)[chain]
        seg = jnp.linalg.norm(jnp.diff(points, axis=1) * extent, axis=-1)  # [n_alive, K+1] mm
        cum = jnp.concatenate([jnp.zeros((n_alive, 1)), jnp.cumsum(seg, axis=1)], axis=1)
        t = s * cum[:, -1]
        j = jnp.sum(t[:, None] > cum[:, 1:-1], axis=1)  # the segment each node lies on
        rows = jnp.arange(n_alive)
        local = (t - cum[rows, j]) / jnp.maximum(seg[rows, j], 1e-12)
        xy = points[rows, j] + local[:, None] * (points[rows, j + 1] - points[rows, j])
        xy = jnp.clip(xy + 0.005 * jax.random.normal(k_jit, xy.shape, jnp.float64), 0.0, 1.0)
        spacing = cum[:, -1] / (count + 1)
        slack = jnp.clip(space.d_max - 1.5 * spacing / diagonal, 0.0, 1.0)
        w_end = jnp.minimum(slack / jnp.maximum(jnp.minimum(fixed_w[a], fixed_w[b])[chain],
                                                1e-12), 1.0)
        w_d = jnp.where(end, jnp.minimum(w_end, jnp.sqrt(slack)), jnp.sqrt(slack))
        w_th = 0.3 + 0.5 * jax.random.uniform(k_w, (n_alive,), dtype=jnp.float64)
        return xy, jnp.stack([w_d, w_th], axis=-1)

    xy, weights = jax.vmap(one)(_design_keys(key, pop_size), ends, ways)
    # The alive free rows of ``base`` take the chain nodes, in row order.
    free_alive = base.alive[:, n_fixed:]
    order = jnp.argsort(~free_alive, axis=1, stable=True)[:, :n_alive] + n_fixed  # [P, n_alive]
    rows = jnp.arange(pop_size)[:, None]
    nodes = base.nodes.at[rows, order, :2].set(xy).at[rows, order, 2:].set(weights)
    return Population(nodes, base.alive)


def enforce_fixed(pop: Population, space: DesignSpace) -> Population:
    """Write the fixed genes into rows ``0 .. n_fixed-1`` and mark them alive (any batch shape)."""
    if space.n_fixed == 0:
        return pop
    fixed = jnp.asarray(space.fixed_array(), dtype=pop.nodes.dtype)
    nodes = pop.nodes.at[..., : space.n_fixed, :].set(fixed)
    alive = pop.alive.at[..., : space.n_fixed].set(True)
    return Population(nodes, alive)


def validate_population(pop: Population, space: DesignSpace) -> Population:
    """Check a user-supplied population at the API boundary; raise ``ValueError`` naming the fault.

    Accepts one design (``nodes [n_max, 4]``) or a batch (``[P, n_max, 4]``). Returns the arrays
    as JAX arrays (float64 nodes, bool alive).
    """
    nodes = np.asarray(pop.nodes)
    alive = np.asarray(pop.alive)
    if nodes.ndim not in (2, 3) or nodes.shape[-2:] != (space.n_max, N_GENES):
        raise ValueError(
            f"nodes must have shape [P, {space.n_max}, {N_GENES}] or [{space.n_max}, {N_GENES}], "
            f"got {nodes.shape}"
        )
    if not np.issubdtype(nodes.dtype, np.floating):
        raise ValueError(f"nodes must be a float array, got dtype {nodes.dtype}")
    if alive.shape != nodes.shape[:-1]:
        raise ValueError(f"alive must have shape {nodes.shape[:-1]}, got {alive.shape}")
    if alive.dtype != np.bool_:
        raise ValueError(f"alive must be a bool array, got dtype {alive.dtype}")
    if not np.isfinite(nodes).all():
        bad = np.argwhere(~np.isfinite(nodes))[0]
        raise ValueError(f"nodes hold a non-finite gene at index {tuple(bad)}")
    out = (nodes < 0) | (nodes > 1)
    if out.any():
        bad = tuple(np.argwhere(out)[0])
        raise ValueError(f"genes must lie in [0, 1]: nodes{list(bad)} = {nodes[bad]!r}")
    if space.n_fixed:
        fixed = space.fixed_array()
        if not alive[..., : space.n_fixed].all():
            raise ValueError("boundary-condition nodes (rows < n_fixed) must be alive")
        if not np.allclose(nodes[..., : space.n_fixed, :], fixed):
            raise ValueError("boundary-condition nodes (rows < n_fixed) differ from the task's")
    return Population(jnp.asarray(nodes, dtype=jnp.float64), jnp.asarray(alive))
