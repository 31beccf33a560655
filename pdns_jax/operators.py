"""Variation operators (paper section 3, "Crossover" and "Mutation").

Two families, each written for one design / one pair and batched with ``vmap``:

* graph genotype (:class:`pdns_jax.genotype.Population`, genes ``[x, y, w_d, w_th]`` in [0, 1]):
  node-wise two-point crossover (CX2Point over the free node rows, ``alive`` travels with its
  row), Gaussian mutation of the position, of ``w_d`` or of ``w_th`` of one alive node, add node,
  remove node, split node. Boundary-condition rows ``0 .. n_fixed - 1`` are never touched.
* real vectors in a box ``[xl, xu]`` (for the standard test problems): simulated binary crossover
  (SBX) and polynomial mutation, as in Deb & Agrawal (1995) / Deb & Goyal (1996), with pymoo's
  conventions (per-variable probabilities, child exchange, clamping).

:func:`graph_variation` and :func:`real_variation` build the engine's variation function
``(key, parents [n, ...]) -> offspring [n, ...]``: parents ``i`` and ``i + n // 2`` are mated, each
pair gives two children, then every child is mutated (an odd last parent is only mutated).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from pdns_jax.genotype import DesignSpace, Population, enforce_fixed

# ----------------------------------------------------------------------------------------------
# graph genotype
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GraphVariation:
    """Probabilities (per offspring) and step sizes of the graph operators; genes are in [0, 1].

    Each mutation is applied independently with its probability, in the order position, ``w_d``,
    ``w_th``, add, remove, split. Gaussian steps are clipped back to [0, 1].

    Attributes:
      p_crossover: probability that a pair is crossed over (otherwise the children are copies).
      p_position, p_w_d, p_w_th: probability of a Gaussian step on ``(x, y)``, ``w_d``, ``w_th``
        of one uniformly chosen alive free node.
      sigma_position, sigma_w_d, sigma_w_th: standard deviations of those steps (gene units).
      p_add: probability of reviving one dead row with uniform random genes.
      p_remove: probability of killing one alive free node (never below ``min_free_nodes``).
      p_split: probability of splitting one alive free node into two, placed at
        ``p +- split_radius * (cos t, sin t)`` with ``t`` uniform (gene units; clipped to [0, 1]);
        both keep the original ``w_d`` and ``w_th``. Needs a dead row, else nothing happens.
      min_free_nodes: fewest alive free nodes a design may keep (crossover children below it are
        replaced by their first parent).
    """

    p_crossover: float = 0.5
    p_position: float = 0.4
    p_w_d: float = 0.2
    p_w_th: float = 0.2
    p_add: float = 0.1
    p_remove: float = 0.1
    p_split: float = 0.05
    sigma_position: float = 0.05
    sigma_w_d: float = 0.1
    sigma_w_th: float = 0.1
    split_radius: float = 0.03
    min_free_nodes: int = 1

    def __post_init__(self):
        for name in (
            "p_crossover",
            "p_position",
            "p_w_d",
            "p_w_th",
            "p_add",
            "p_remove",
            "p_split",
        ):
            p = getattr(self, name)
            if not (0.0 <= p <= 1.0):
                raise ValueError(f"GraphVariation: {name} must lie in [0, 1], got {p!r}")
        for name in ("sigma_position", "sigma_w_d", "sigma_w_th", "split_radius"):
            s = getattr(self, name)
            if not (np.isfinite(s) and s >= 0):
                raise ValueError(f"GraphVariation: {name} must be finite and >= 0, got {s!r}")
        if not (isinstance(self.min_free_nodes, int) and self.min_free_nodes >= 0):
            raise ValueError(
                f"GraphVariation: min_free_nodes must be an integer >= 0, got {self.min_free_nodes!r}"
            )


def _pick(key, mask):
    """Uniformly random index among the ``True`` entries of ``mask`` and whether there is one."""
    score = jnp.where(mask, jax.random.uniform(key, mask.shape), -1.0)
    return score.argmax(), mask.any()


def _free(space: DesignSpace):
    return jnp.asarray(~space.fixed_mask)


def cx_two_point(key, a: Population, b: Population, space: DesignSpace):
    """Node-wise two-point crossover of one pair (``nodes [n_max, 4]``, ``alive [n_max]``).

    Two cut points are drawn uniformly in ``0 .. n_free`` and the free rows between them are
    swapped with their ``alive`` flags; fixed rows stay. Returns ``(child_a, child_b)``.
    """
    n_free = space.n_max - space.n_fixed
    cuts = jnp.sort(jax.random.randint(key, (2,), 0, n_free + 1)) + space.n_fixed
    rows = jnp.arange(space.n_max)
    swap = (rows >= cuts[0]) & (rows < cuts[1])
    ca = Population(jnp.where(swap[:, None], b.nodes, a.nodes), jnp.where(swap, b.alive, a.alive))
    cb = Population(jnp.where(swap[:, None], a.nodes, b.nodes), jnp.where(swap, a.alive, b.alive))
    return ca, cb


def mutate_genes(key, x: Population, space: DesignSpace, cols: slice, sigma: float) -> Population:
    """Gaussian step ``N(0, sigma^2)`` on genes ``cols`` of one alive free node, clipped to [0, 1]."""
    k_node, k_step = jax.random.split(key)
    i, ok = _pick(k_node, x.alive & _free(space))
    row = x.nodes[i]
    width = cols.stop - cols.start
    step = sigma * jax.random.normal(k_step, (width,), x.nodes.dtype)
    new = row.at[cols].set(jnp.clip(row[cols] + step, 0.0, 1.0))
    return Population(x.nodes.at[i].set(jnp.where(ok, new, row)), x.alive)


def add_node(key, x: Population, space: DesignSpace) -> Population:
    """Revive one uniformly chosen dead row with uniform genes (nothing when all rows live)."""
    k_row, k_genes = jax.random.split(key)
    j, ok = _pick(k_row, ~x.alive & _free(space))
    genes = jax.random.uniform(k_genes, (x.nodes.shape[-1],), x.nodes.dtype)
    return Population(
        x.nodes.at[j].set(jnp.where(ok, genes, x.nodes[j])), x.alive.at[j].set(x.alive[j] | ok)
    )


def remove_node(key, x: Population, space: DesignSpace, min_free_nodes: int = 1) -> Population:
    """Kill one uniformly chosen alive free node unless only ``min_free_nodes`` remain."""
    live = x.alive & _free(space)
    i, ok = _pick(key, live)
    ok = ok & (live.sum() > min_free_nodes)
    return Population(x.nodes, x.alive.at[i].set(x.alive[i] & ~ok))


def split_node(key, x: Population, space: DesignSpace, radius: float) -> Population:
    """Split one alive free node into two at ``p +- radius (cos t, sin t)`` (needs a dead row)."""
    k_node, k_row, k_angle = jax.random.split(key, 3)
    free = _free(space)
    i, has_node = _pick(k_node, x.alive & free)
    j, has_room = _pick(k_row, ~x.alive & free)
    ok = has_node & has_room
    t = jax.random.uniform(k_angle, (), x.nodes.dtype, 0.0, 2.0 * jnp.pi)
    u = radius * jnp.stack([jnp.cos(t), jnp.sin(t)])
    row = x.nodes[i]
    plus = row.at[:2].set(jnp.clip(row[:2] + u, 0.0, 1.0))
    minus = row.at[:2].set(jnp.clip(row[:2] - u, 0.0, 1.0))
    nodes = x.nodes.at[i].set(jnp.where(ok, plus, row))
    nodes = nodes.at[j].set(jnp.where(ok, minus, nodes[j]))
    return Population(nodes, x.alive.at[j].set(x.alive[j] | ok))


def mutate(key, x: Population, space: DesignSpace, cfg: GraphVariation) -> Population:
    """All graph mutations of one design, each with its probability (see :class:`GraphVariation`)."""
    keys = jax.random.split(key, 7)
    coin = jax.random.uniform(keys[0], (6,))
    steps = [
        (cfg.p_position, lambda k, y: mutate_genes(k, y, space, slice(0, 2), cfg.sigma_position)),
        (cfg.p_w_d, lambda k, y: mutate_genes(k, y, space, slice(2, 3), cfg.sigma_w_d)),
        (cfg.p_w_th, lambda k, y: mutate_genes(k, y, space, slice(3, 4), cfg.sigma_w_th)),
        (cfg.p_add, lambda k, y: add_node(k, y, space)),
        (cfg.p_remove, lambda k, y: remove_node(k, y, space, cfg.min_free_nodes)),
        (cfg.p_split, lambda k, y: split_node(k, y, space, cfg.split_radius)),
    ]
    for n, (p, op) in enumerate(steps):  # six fixed operators: unrolled at trace time
        if p == 0:
            continue
        y = op(keys[n + 1], x)
        x = jax.tree_util.tree_map(lambda new, old, c=coin[n] < p: jnp.where(c, new, old), y, x)
    return enforce_fixed(x, space)


def _pairs(parents, fn, key):
    """Mate ``i`` with ``i + n // 2`` by ``fn(key, a, b) -> (c1, c2)``; keep an odd last one."""
    n = jax.tree_util.tree_leaves(parents)[0].shape[0]
    half = n // 2
    a = jax.tree_util.tree_map(lambda t: t[:half], parents)
    b = jax.tree_util.tree_map(lambda t: t[half : 2 * half], parents)
    c1, c2 = jax.vmap(fn)(jax.random.split(key, half), a, b)
    rest = jax.tree_util.tree_map(lambda t: t[2 * half :], parents)
    return jax.tree_util.tree_map(lambda *t: jnp.concatenate(t), c1, c2, rest)


def graph_variation(space: DesignSpace, cfg: GraphVariation = GraphVariation()) -> Callable:
    """Variation function ``(key, parents: Population [n]) -> offspring: Population [n]``."""
    free = _free(space)

    def cross(key, a, b):
        k_do, k_cx = jax.random.split(key)
        ca, cb = cx_two_point(k_cx, a, b, space)
        do = jax.random.uniform(k_do) < cfg.p_crossover
        # a child left with too few free nodes is replaced by its parent
        keep_a = do & ((ca.alive & free).sum() >= cfg.min_free_nodes)
        keep_b = do & ((cb.alive & free).sum() >= cfg.min_free_nodes)
        ca = jax.tree_util.tree_map(lambda c, p: jnp.where(keep_a, c, p), ca, a)
        cb = jax.tree_util.tree_map(lambda c, p: jnp.where(keep_b, c, p), cb, b)
        return ca, cb

    def variation(key, parents: Population) -> Population:
        k_cx, k_mut = jax.random.split(key)
        children = _pairs(parents, cross, k_cx)
        n = children.nodes.shape[0]
        return jax.vmap(lambda k, x: mutate(k, x, space, cfg))(jax.random.split(k_mut, n), children)

    return variation


# ----------------------------------------------------------------------------------------------
# real vectors
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RealVariation:
    """SBX + polynomial mutation settings (defaults: pymoo's NSGA-II).

    Attributes:
      p_crossover: probability that a pair is crossed over.
      eta_c: SBX distribution index; prob_var_c: per-variable SBX probability;
      prob_exchange: per-variable probability of swapping the two children's values.
      eta_m: polynomial-mutation distribution index; prob_var_m: per-variable mutation probability
        (``None``: ``min(0.5, 1 / n_var)``).
    """

    p_crossover: float = 0.9
    eta_c: float = 15.0
    prob_var_c: float = 0.5
    prob_exchange: float = 0.5
    eta_m: float = 20.0
    prob_var_m: float | None = None

    def __post_init__(self):
        for name in ("p_crossover", "prob_var_c", "prob_exchange"):
            if not (0.0 <= getattr(self, name) <= 1.0):
                raise ValueError(
                    f"RealVariation: {name} must lie in [0, 1], got {getattr(self, name)!r}"
                )
        if self.prob_var_m is not None and not (0.0 <= self.prob_var_m <= 1.0):
            raise ValueError(
                f"RealVariation: prob_var_m must lie in [0, 1], got {self.prob_var_m!r}"
            )
        if not (self.eta_c > 0 and self.eta_m > 0):
            raise ValueError(
                f"RealVariation: eta_c, eta_m must be > 0, got {self.eta_c}, {self.eta_m}"
            )


def _betaq(beta, u, eta):
    alpha = 2.0 - beta ** -(eta + 1.0)
    low = (u * alpha) ** (1.0 / (eta + 1.0))
    high = (1.0 / jnp.maximum(2.0 - u * alpha, 1e-300)) ** (1.0 / (eta + 1.0))
    return jnp.where(u <= 1.0 / alpha, low, high)


def sbx(key, a, b, xl, xu, *, eta: float = 15.0, prob_var: float = 0.5, prob_exchange=0.5):
    """Bounded simulated binary crossover of one pair ``a, b [n_var]``; returns ``(c1, c2)``."""
    k_var, k_u, k_x = jax.random.split(key, 3)
    eps = 1e-14
    cross = (jax.random.uniform(k_var, a.shape) < prob_var) & (jnp.abs(a - b) > eps) & (xu > xl)
    y1, y2 = jnp.minimum(a, b), jnp.maximum(a, b)
    delta = jnp.where(cross, y2 - y1, 1.0)
    u = jax.random.uniform(k_u, a.shape, a.dtype)
    bq1 = _betaq(1.0 + 2.0 * (y1 - xl) / delta, u, eta)
    bq2 = _betaq(1.0 + 2.0 * (xu - y2) / delta, u, eta)
    lo = 0.5 * ((y1 + y2) - bq1 * delta)
    hi = 0.5 * ((y1 + y2) + bq2 * delta)
    small_first = a < b
    c1, c2 = jnp.where(small_first, lo, hi), jnp.where(small_first, hi, lo)
    swap = (jax.random.uniform(k_x, a.shape) < prob_exchange) ^ (a > b)
    c1, c2 = jnp.where(swap, c2, c1), jnp.where(swap, c1, c2)
    c1 = jnp.clip(jnp.where(cross, c1, a), xl, xu)
    c2 = jnp.clip(jnp.where(cross, c2, b), xl, xu)
    return c1, c2


def polynomial_mutation(key, x, xl, xu, *, eta: float = 20.0, prob_var: float | None = None):
    """Bounded polynomial mutation of one vector ``x [n_var]`` (each variable with ``prob_var``)."""
    n_var = x.shape[-1]
    p = min(0.5, 1.0 / n_var) if prob_var is None else prob_var
    k_var, k_u = jax.random.split(key)
    mut = (jax.random.uniform(k_var, x.shape) < p) & (xu > xl)
    span = jnp.where(xu > xl, xu - xl, 1.0)
    d1, d2 = (x - xl) / span, (xu - x) / span
    u = jax.random.uniform(k_u, x.shape, x.dtype)
    power = 1.0 / (eta + 1.0)
    lo = (2.0 * u + (1.0 - 2.0 * u) * (1.0 - d1) ** (eta + 1.0)) ** power - 1.0
    hi = 1.0 - (2.0 * (1.0 - u) + 2.0 * (u - 0.5) * (1.0 - d2) ** (eta + 1.0)) ** power
    y = x + jnp.where(u <= 0.5, lo, hi) * span
    return jnp.where(mut, jnp.clip(y, xl, xu), x)


def real_variation(xl, xu, cfg: RealVariation = RealVariation()) -> Callable:
    """Variation function ``(key, parents [n, n_var]) -> offspring [n, n_var]`` in ``[xl, xu]``."""
    xl = jnp.asarray(xl, jnp.float64)
    xu = jnp.asarray(xu, jnp.float64)
    if xl.ndim != 1 or xl.shape != xu.shape or not bool(jnp.all(xu >= xl)):
        raise ValueError(f"bounds must be two 1-D arrays with xl <= xu, got {xl} and {xu}")

    def cross(key, a, b):
        k_do, k_cx = jax.random.split(key)
        c1, c2 = sbx(
            k_cx,
            a,
            b,
            xl,
            xu,
            eta=cfg.eta_c,
            prob_var=cfg.prob_var_c,
            prob_exchange=cfg.prob_exchange,
        )
        do = jax.random.uniform(k_do) < cfg.p_crossover
        return jnp.where(do, c1, a), jnp.where(do, c2, b)

    def variation(key, parents):
        if parents.ndim != 2 or parents.shape[1] != xl.shape[0]:
            raise ValueError(f"parents must be [n, {xl.shape[0]}], got shape {parents.shape}")
        k_cx, k_mut = jax.random.split(key)
        children = _pairs(parents, cross, k_cx)
        keys = jax.random.split(k_mut, children.shape[0])
        mutate_one = lambda k, x: polynomial_mutation(
            k,
            x,
            xl,
            xu,
            eta=cfg.eta_m,  # noqa: E731
            prob_var=cfg.prob_var_m,
        )
        return jax.vmap(mutate_one)(keys, children)

    return variation
