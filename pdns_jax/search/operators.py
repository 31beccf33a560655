"""Variation operators (paper section 3, "Crossover" and "Mutation").

Two families, each written for one design / one pair and batched with ``vmap``:

* graph genotype (:class:`pdns_jax.design.genotype.Population`, genes ``[x, y, w_d, w_th]`` in
  [0, 1]):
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

from pdns_jax.design.genotype import DesignSpace, Population, enforce_fixed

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
                "GraphVariation: min_free_nodes must be an integer >= 0, "
                f"got {self.min_free_nodes!r}"
            )


# Operators take pre-drawn uniforms ``u`` instead of keys: a few batch-wide draws compile and
# run far faster on CPU than one threefry call per operator per design.


def _pick(u, mask):
    """One-hot ``[n_max]`` of a uniformly random ``True`` entry of ``mask`` (all False if none).

    ``u`` is one uniform in [0, 1): the ``floor(u * count)``-th ``True`` entry is chosen. One-hot
    masks and ``where`` instead of index scatters: batched scatters are slow on CPU.
    """
    n = mask.shape[0]
    # running count by a triangular product: XLA's cumsum lowers to a slow reduce-window on CPU
    upper = jnp.asarray(np.triu(np.ones((n, n), np.float32)))
    running = mask.astype(jnp.float32) @ upper
    count = running[-1]
    r = jnp.minimum(jnp.floor(u * count), count - 1)
    return mask & (running == r + 1)


def _free(space: DesignSpace):
    return jnp.asarray(~space.fixed_mask)


def _cx(u, a: Population, b: Population, space: DesignSpace):
    n_free = space.n_max - space.n_fixed
    cuts = jnp.minimum(jnp.floor(u * (n_free + 1)), n_free).astype(jnp.int32)
    lo, hi = jnp.min(cuts) + space.n_fixed, jnp.max(cuts) + space.n_fixed
    rows = jnp.arange(space.n_max)
    swap = (rows >= lo) & (rows < hi)
    ca = Population(jnp.where(swap[:, None], b.nodes, a.nodes), jnp.where(swap, b.alive, a.alive))
    cb = Population(jnp.where(swap[:, None], a.nodes, b.nodes), jnp.where(swap, a.alive, b.alive))
    return ca, cb


def cx_two_point(key, a: Population, b: Population, space: DesignSpace):
    """Node-wise two-point crossover of one pair (``nodes [n_max, 4]``, ``alive [n_max]``).

    Two cut points are drawn uniformly in ``0 .. n_free`` and the free rows between them are
    swapped with their ``alive`` flags; fixed rows stay. Returns ``(child_a, child_b)``.
    """
    return _cx(jax.random.uniform(key, (2,)), a, b, space)


def _genes(u, z, x: Population, space, cols: slice, sigma):
    sel = _pick(u, x.alive & _free(space))
    width = cols.stop - cols.start
    col = (jnp.arange(x.nodes.shape[-1]) >= cols.start) & (
        jnp.arange(x.nodes.shape[-1]) < cols.stop
    )
    step = jnp.zeros(x.nodes.shape[-1], x.nodes.dtype).at[cols].set(sigma * z[:width])
    hit = sel[:, None] & col[None]
    return Population(jnp.where(hit, jnp.clip(x.nodes + step, 0.0, 1.0), x.nodes), x.alive)


def mutate_genes(key, x: Population, space: DesignSpace, cols: slice, sigma: float) -> Population:
    """Gaussian step ``N(0, sigma^2)`` on genes ``cols`` of one alive free node, clipped."""
    k_node, k_step = jax.random.split(key)
    z = jax.random.normal(k_step, (cols.stop - cols.start,), x.nodes.dtype)
    return _genes(jax.random.uniform(k_node), z, x, space, cols, sigma)


def _add(u, x: Population, space):
    sel = _pick(u[0], ~x.alive & _free(space))
    genes = u[1 : 1 + x.nodes.shape[-1]].astype(x.nodes.dtype)
    return Population(jnp.where(sel[:, None], genes, x.nodes), x.alive | sel)


def add_node(key, x: Population, space: DesignSpace) -> Population:
    """Revive one uniformly chosen dead row with uniform genes (nothing when all rows live)."""
    return _add(jax.random.uniform(key, (1 + x.nodes.shape[-1],), x.nodes.dtype), x, space)


def _remove(u, x: Population, space, min_free_nodes):
    live = x.alive & _free(space)
    sel = _pick(u, live) & (live.sum() > min_free_nodes)
    return Population(x.nodes, x.alive & ~sel)


def remove_node(key, x: Population, space: DesignSpace, min_free_nodes: int = 1) -> Population:
    """Kill one uniformly chosen alive free node unless only ``min_free_nodes`` remain."""
    return _remove(jax.random.uniform(key), x, space, min_free_nodes)


def _split(u, x: Population, space, radius):
    free = _free(space)
    src = _pick(u[0], x.alive & free)
    dst = _pick(u[1], ~x.alive & free)
    ok = src.any() & dst.any()
    src, dst = src & ok, dst & ok
    t = 2.0 * jnp.pi * u[2].astype(x.nodes.dtype)
    step = radius * jnp.stack([jnp.cos(t), jnp.sin(t), jnp.zeros_like(t), jnp.zeros_like(t)])
    row = jnp.where(src[:, None], x.nodes, 0.0).sum(0)
    pos = jnp.arange(x.nodes.shape[-1]) < 2
    minus = jnp.where(pos, jnp.clip(row - step, 0.0, 1.0), row)
    nodes = jnp.where(src[:, None] & pos[None], jnp.clip(x.nodes + step, 0.0, 1.0), x.nodes)
    nodes = jnp.where(dst[:, None], minus, nodes)
    return Population(nodes, x.alive | dst)


def split_node(key, x: Population, space: DesignSpace, radius: float) -> Population:
    """Split one alive free node into two at ``p +- radius (cos t, sin t)`` (needs a dead row)."""
    return _split(jax.random.uniform(key, (3,), x.nodes.dtype), x, space, radius)


_N_UNIFORMS = 18  # 6 coins; picks for 3 Gaussian steps; add (pick + 4 genes); remove; split (3)


def _mutate(u, z, x: Population, space: DesignSpace, cfg: GraphVariation) -> Population:
    coin = u[:6]
    steps = [
        (cfg.p_position, lambda y: _genes(u[6], z[:2], y, space, slice(0, 2), cfg.sigma_position)),
        (cfg.p_w_d, lambda y: _genes(u[7], z[2:3], y, space, slice(2, 3), cfg.sigma_w_d)),
        (cfg.p_w_th, lambda y: _genes(u[8], z[3:], y, space, slice(3, 4), cfg.sigma_w_th)),
        (cfg.p_add, lambda y: _add(u[9:14], y, space)),
        (cfg.p_remove, lambda y: _remove(u[14], y, space, cfg.min_free_nodes)),
        (cfg.p_split, lambda y: _split(u[15:18], y, space, cfg.split_radius)),
    ]
    for m, (p, op) in enumerate(steps):  # six fixed operators: unrolled at trace time
        if p == 0:
            continue
        y = op(x)
        x = jax.tree_util.tree_map(lambda new, old, c=coin[m] < p: jnp.where(c, new, old), y, x)
    return enforce_fixed(x, space)


def mutate(key, x: Population, space: DesignSpace, cfg: GraphVariation) -> Population:
    """All graph mutations of one design, each with its probability (:class:`GraphVariation`)."""
    k_u, k_z = jax.random.split(key)
    u = jax.random.uniform(k_u, (_N_UNIFORMS,))
    return _mutate(u, jax.random.normal(k_z, (4,), x.nodes.dtype), x, space, cfg)


def _halves(parents):
    n = jax.tree_util.tree_leaves(parents)[0].shape[0]
    half = n // 2
    a = jax.tree_util.tree_map(lambda t: t[:half], parents)
    b = jax.tree_util.tree_map(lambda t: t[half : 2 * half], parents)
    rest = jax.tree_util.tree_map(lambda t: t[2 * half :], parents)
    return half, a, b, rest


def _concat(*trees):
    return jax.tree_util.tree_map(lambda *t: jnp.concatenate(t), *trees)


def graph_variation(space: DesignSpace, cfg: GraphVariation = GraphVariation()) -> Callable:
    """Variation function ``(key, parents: Population [n]) -> offspring: Population [n]``.

    Parents ``i`` and ``i + n // 2`` are crossed over with probability ``p_crossover`` (two
    children), then every child goes through :func:`mutate`.
    """
    free = _free(space)

    def cross(u, a, b):
        ca, cb = _cx(u[1:], a, b, space)
        do = u[0] < cfg.p_crossover
        # a child left with too few free nodes is replaced by its parent
        keep_a = do & ((ca.alive & free).sum() >= cfg.min_free_nodes)
        keep_b = do & ((cb.alive & free).sum() >= cfg.min_free_nodes)
        ca = jax.tree_util.tree_map(lambda c, p: jnp.where(keep_a, c, p), ca, a)
        cb = jax.tree_util.tree_map(lambda c, p: jnp.where(keep_b, c, p), cb, b)
        return ca, cb

    def variation(key, parents: Population) -> Population:
        k_cx, k_u, k_z = jax.random.split(key, 3)
        half, a, b, rest = _halves(parents)
        c1, c2 = jax.vmap(cross)(jax.random.uniform(k_cx, (half, 3)), a, b)
        children = _concat(c1, c2, rest)
        n = children.nodes.shape[0]
        u = jax.random.uniform(k_u, (n, _N_UNIFORMS))
        z = jax.random.normal(k_z, (n, 4), children.nodes.dtype)
        # materialise draws and children: otherwise XLA fuses their producers into every consumer
        u, z, children = jax.lax.optimization_barrier((u, z, children))
        return jax.vmap(lambda ui, zi, x: _mutate(ui, zi, x, space, cfg))(u, z, children)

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


def _sbx(u, a, b, xl, xu, eta, prob_var, prob_exchange):
    eps = 1e-14
    cross = (u[0] < prob_var) & (jnp.abs(a - b) > eps) & (xu > xl)
    y1, y2 = jnp.minimum(a, b), jnp.maximum(a, b)
    delta = jnp.where(cross, y2 - y1, 1.0)
    bq1 = _betaq(1.0 + 2.0 * (y1 - xl) / delta, u[1], eta)
    bq2 = _betaq(1.0 + 2.0 * (xu - y2) / delta, u[1], eta)
    lo = 0.5 * ((y1 + y2) - bq1 * delta)
    hi = 0.5 * ((y1 + y2) + bq2 * delta)
    small_first = a < b
    c1, c2 = jnp.where(small_first, lo, hi), jnp.where(small_first, hi, lo)
    swap = (u[2] < prob_exchange) ^ (a > b)
    c1, c2 = jnp.where(swap, c2, c1), jnp.where(swap, c1, c2)
    c1 = jnp.clip(jnp.where(cross, c1, a), xl, xu)
    c2 = jnp.clip(jnp.where(cross, c2, b), xl, xu)
    return c1, c2


def sbx(key, a, b, xl, xu, *, eta: float = 15.0, prob_var: float = 0.5, prob_exchange=0.5):
    """Bounded simulated binary crossover of one pair ``a, b [n_var]``; returns ``(c1, c2)``.

    Each variable is crossed with ``prob_var`` (not when the parents agree to 1e-14); the spread
    factor follows Deb's bounded SBX with index ``eta``; values are then swapped between the
    children with ``prob_exchange`` and clamped to ``[xl, xu]``.
    """
    u = jax.random.uniform(key, (3, *a.shape), a.dtype)
    return _sbx(u, a, b, xl, xu, eta, prob_var, prob_exchange)


def _pm(u, x, xl, xu, eta, p):
    mut = (u[0] < p) & (xu > xl)
    span = jnp.where(xu > xl, xu - xl, 1.0)
    d1, d2 = (x - xl) / span, (xu - x) / span
    r = u[1]
    power = 1.0 / (eta + 1.0)
    lo = (2.0 * r + (1.0 - 2.0 * r) * (1.0 - d1) ** (eta + 1.0)) ** power - 1.0
    hi = 1.0 - (2.0 * (1.0 - r) + 2.0 * (r - 0.5) * (1.0 - d2) ** (eta + 1.0)) ** power
    y = x + jnp.where(r <= 0.5, lo, hi) * span
    return jnp.where(mut, jnp.clip(y, xl, xu), x)


def polynomial_mutation(key, x, xl, xu, *, eta: float = 20.0, prob_var: float | None = None):
    """Bounded polynomial mutation of one vector ``x [n_var]`` (each variable with ``prob_var``,
    default ``min(0.5, 1 / n_var)``), clamped to ``[xl, xu]``."""
    p = min(0.5, 1.0 / x.shape[-1]) if prob_var is None else prob_var
    return _pm(jax.random.uniform(key, (2, *x.shape), x.dtype), x, xl, xu, eta, p)


def real_variation(xl, xu, cfg: RealVariation = RealVariation()) -> Callable:
    """Variation function ``(key, parents [n, n_var]) -> offspring [n, n_var]`` in ``[xl, xu]``.

    Parents ``i`` and ``i + n // 2`` are crossed by :func:`sbx` with probability ``p_crossover``,
    then every child goes through :func:`polynomial_mutation`.
    """
    xl = jnp.asarray(xl, jnp.float64)
    xu = jnp.asarray(xu, jnp.float64)
    if xl.ndim != 1 or xl.shape != xu.shape or not bool(jnp.all(xu >= xl)):
        raise ValueError(f"bounds must be two 1-D arrays with xl <= xu, got {xl} and {xu}")
    n_var = xl.shape[0]
    p_m = min(0.5, 1.0 / n_var) if cfg.prob_var_m is None else cfg.prob_var_m

    def cross(u, a, b):
        c1, c2 = _sbx(u[1:], a, b, xl, xu, cfg.eta_c, cfg.prob_var_c, cfg.prob_exchange)
        do = u[0, 0] < cfg.p_crossover
        return jnp.where(do, c1, a), jnp.where(do, c2, b)

    def variation(key, parents):
        if parents.ndim != 2 or parents.shape[1] != n_var:
            raise ValueError(f"parents must be [n, {n_var}], got shape {parents.shape}")
        k_cx, k_mut = jax.random.split(key)
        half, a, b, rest = _halves(parents)
        u_cx = jax.random.uniform(k_cx, (half, 4, n_var), parents.dtype)
        c1, c2 = jax.vmap(cross)(u_cx, a, b)
        children = jnp.concatenate([c1, c2, rest])
        u_m = jax.random.uniform(k_mut, (children.shape[0], 2, n_var), parents.dtype)
        return jax.vmap(lambda u, x: _pm(u, x, xl, xu, cfg.eta_m, p_m))(u_m, children)

    return variation
