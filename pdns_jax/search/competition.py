"""Competition fitness and truncation of Pareto Dominated Novelty Search (paper section 3).

Objectives are minimised. For individual ``i`` the dominating set is
``D_i = {j : f_j <= f_i componentwise and f_j < f_i in one component}`` (paper eq. 1-2); its
competition fitness (eq. 3) is the mean Euclidean descriptor distance to the ``k`` nearest members
of ``D_i`` (the mean over all of ``D_i`` when ``|D_i| < k``) and ``+inf`` when ``D_i`` is empty.

Robust extensions, all expressed through one *constraint-domination* relation ``j > i``:

* a row is *valid* when its objectives, descriptors and constraint are finite; every valid row
  dominates every invalid one, and invalid rows dominate nothing (non-finite = worst);
* with a constraint value ``g`` (feasible when ``g <= 0``, violation ``max(g, 0)``), a row with a
  smaller violation dominates (Deb's constraint-domination); two feasible rows compare by Pareto.

Non-finite descriptor entries are read as 0 so that no NaN reaches a distance.
All ``N x N`` work is done in row chunks, so memory grows as ``chunk * N``, not ``N**2``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax

# Elements of one [chunk, N] block: 2**16 float64 = 512 KiB, well inside a core's L2 cache.
# Measured on the 2-core CPU here: N = 600, 100 rows per chunk 1.8-2.1 ms, 300 rows 3.1-4.6 ms,
# 436 rows (unbalanced, padded) 7 ms; N = 4096, 16-64 rows 106-114 ms, 1024 rows 192 ms.
_CHUNK_ELEMENTS = 2**16


def _chunk_rows(n: int, width: int) -> int:
    """Rows per chunk; ``width`` counts only above ``_UNROLL`` (then ``[C, N, width]`` blocks)."""
    per_row = n * (width if width > _UNROLL else 1)
    most = max(8, min(n, _CHUNK_ELEMENTS // max(1, per_row))) if n > 8 else n
    n_chunks = -(-n // most)
    return int(-(-n // n_chunks))  # balanced: padding stays below n_chunks rows


def _prepare(objectives, descriptors, constraints):
    """Validity mask, violation and sanitised arrays (no NaN leaves this function)."""
    f = jnp.asarray(objectives)
    d = jnp.asarray(descriptors)
    dtype = jnp.result_type(f.dtype, d.dtype, jnp.float32)
    f, d = f.astype(dtype), d.astype(dtype)
    g = jnp.zeros(f.shape[0], dtype) if constraints is None else jnp.asarray(constraints, dtype)
    valid = jnp.isfinite(f).all(-1) & jnp.isfinite(d).all(-1) & jnp.isfinite(g)
    violation = jnp.where(valid, jnp.maximum(g, 0), jnp.inf)
    f = jnp.where(valid[:, None], f, 0)
    d = jnp.where(jnp.isfinite(d), d, 0)
    return f, d, violation, valid


_UNROLL = 32  # up to this many objectives / descriptor dimensions, loop over columns


def _dominated_by(f_c, v_c, ok_c, f, v, ok):
    """``out[a, j]``: row ``j`` constraint-dominates chunk row ``a``; ``[C, N]`` bool."""
    if f.shape[1] <= _UNROLL:  # column by column: no [C, N, m] block, no small-axis reduction
        le = lt = None
        for c in range(f.shape[1]):
            a, b = f[None, :, c], f_c[:, None, c]
            le = (a <= b) if le is None else le & (a <= b)
            lt = (a < b) if lt is None else lt | (a < b)
    else:
        le = jnp.all(f[None] <= f_c[:, None], -1)
        lt = jnp.any(f[None] < f_c[:, None], -1)
    feasible = (v_c[:, None] == 0) & (v[None] == 0)
    both = ok_c[:, None] & ok[None]
    return (both & ((feasible & le & lt) | (v[None] < v_c[:, None]))) | (~ok_c[:, None] & ok[None])


def _sq_distance(d_c, d):
    """Squared Euclidean distances ``[C, N]`` from explicit differences.

    Not the Gram form ``|a|^2 + |b|^2 - 2ab``: its cancellation gives duplicates a distance of
    ``~1e-8`` instead of 0 and breaks exact ties.
    """
    if d.shape[1] <= _UNROLL:
        out = jnp.zeros((d_c.shape[0], d.shape[0]), d.dtype)
        for c in range(d.shape[1]):
            out = out + jnp.square(d_c[:, None, c] - d[None, :, c])
        return out
    return jnp.square(d_c[:, None, :] - d[None, :, :]).sum(-1)


def _pairwise_distance(d_c, d):
    """Euclidean distances ``[C, N]``."""
    return jnp.sqrt(_sq_distance(d_c, d))


def _map_chunks(fn, n, chunk, *arrays):
    """Apply ``fn(rows_of_each_array, row_ids)`` to row chunks, concatenate the outputs."""
    if chunk >= n:
        return fn(*arrays, jnp.arange(n))
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n
    ids = jnp.arange(n_chunks * chunk).reshape(n_chunks, chunk)
    blocks = [
        jnp.pad(a, [(0, pad)] + [(0, 0)] * (a.ndim - 1)).reshape(n_chunks, chunk, *a.shape[1:])
        for a in arrays
    ]
    out = lax.map(lambda xs: fn(*xs[:-1], xs[-1]), (*blocks, ids))
    return jax.tree_util.tree_map(lambda o: o.reshape(n_chunks * chunk, *o.shape[2:])[:n], out)


def _k_smallest(sq, k):
    """Over the ``k`` smallest finite entries of each row of the squared distances ``sq``: the
    sum of their square roots, their count and the largest of them (squared).

    ``k`` passes of a row minimum; equal values are taken together with their multiplicity, so
    ties and duplicates count exactly (no index sort: sorts are slow on CPU backends). Square
    roots are taken of the ``k`` selected values only.
    """
    total = jnp.zeros(sq.shape[:-1], sq.dtype)
    count = jnp.zeros(sq.shape[:-1], jnp.int32)
    kth = jnp.full(sq.shape[:-1], -jnp.inf, sq.dtype)
    for i in range(k):
        low = sq.min(-1)
        hit = sq <= low[..., None]
        take = jnp.where(jnp.isfinite(low), jnp.minimum(hit.sum(-1), k - count), 0)
        total = total + jnp.where(take > 0, take * jnp.sqrt(jnp.maximum(low, 0)), 0)
        kth = jnp.where(take > 0, low, kth)
        count = count + take
        if i + 1 < k:
            sq = jnp.where(hit, jnp.inf, sq)
    return total, count, kth


def _fitness(f, d, v, ok, k, chunk=None):
    n = f.shape[0]

    def rows(f_c, d_c, v_c, ok_c, _ids):
        dom = _dominated_by(f_c, v_c, ok_c, f, v, ok)
        total, count, _ = _k_smallest(jnp.where(dom, _sq_distance(d_c, d), jnp.inf), k)
        return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.inf)

    chunk = _chunk_rows(n, max(f.shape[1], d.shape[1])) if chunk is None else chunk
    return _map_chunks(rows, n, chunk, f, d, v, ok)


def competition_fitness(
    objectives: jax.Array,
    descriptors: jax.Array,
    *,
    k: int = 3,
    constraints: jax.Array | None = None,
) -> jax.Array:
    """Competition fitness of each individual (paper eq. 3; larger is better).

    Args:
      objectives: ``[N, m]`` objective values, minimised. Rows with a non-finite value are the
        worst: every finite row dominates them.
      descriptors: ``[N, d]`` behavioural descriptors.
      k: number of nearest dominating individuals averaged (static, >= 1).
      constraints: optional ``[N]`` constraint values ``g`` (feasible when ``g <= 0``); with them
        the relation is constraint-domination (see :func:`competition_fitness_constrained`).

    Returns:
      ``[N]`` mean Euclidean descriptor distance to the ``k`` nearest individuals that
      Pareto-dominate each one (all of them when fewer than ``k`` do), ``+inf`` when none does.

    Jittable and vmappable; memory is bounded by chunking rows (``N = 16384`` fits in 2 GB).
    """
    objectives, descriptors = jnp.asarray(objectives), jnp.asarray(descriptors)
    if constraints is not None:
        constraints = jnp.asarray(constraints)
    return competition_fitness_constrained(objectives, descriptors, constraints, k=k)


@functools.partial(jax.jit, static_argnames="k")
def competition_fitness_constrained(
    objectives: jax.Array, descriptors: jax.Array, constraints: jax.Array | None, *, k: int
) -> jax.Array:
    """:func:`competition_fitness` under constraint-domination.

    ``constraints`` ``[N]`` (or ``None``): constraint value ``g``, feasible when ``g <= 0``;
    a smaller violation ``max(g, 0)`` dominates, feasible rows compare by Pareto dominance.
    """
    _check(objectives, descriptors, constraints, k)
    return _fitness(*_prepare(objectives, descriptors, constraints), k)


def _check(objectives, descriptors, constraints, k):
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    if objectives.ndim != 2 or descriptors.ndim != 2:
        raise ValueError(
            f"objectives [N, m] and descriptors [N, d] must be 2-D, got shapes "
            f"{objectives.shape} and {descriptors.shape}"
        )
    if objectives.shape[0] != descriptors.shape[0]:
        raise ValueError(
            f"objectives and descriptors must have the same N, got {objectives.shape[0]} and "
            f"{descriptors.shape[0]}"
        )
    if constraints is not None and constraints.shape != objectives.shape[:1]:
        raise ValueError(
            f"constraints must have shape [{objectives.shape[0]}], got {constraints.shape}"
        )


def dominance_matrix(objectives: jax.Array, constraints: jax.Array | None = None) -> jax.Array:
    """Dense ``[N, N]`` bool: ``out[i, j]`` = row ``j`` constraint-dominates row ``i``."""
    f, _, v, ok = _prepare(objectives, jnp.zeros((objectives.shape[0], 1)), constraints)
    return _dominated_by(f, v, ok, f, v, ok)


def prune_most_crowded(
    descriptors: jax.Array,
    mask: jax.Array,
    n_keep: int,
    *,
    k: int,
    protect: jax.Array | None = None,
    first: jax.Array | None = None,
):
    """Remove the most crowded member of ``mask`` one at a time until ``n_keep`` remain.

    Crowding of a member is its mean descriptor distance to its ``k`` nearest remaining members
    (the tie-break among non-dominated individuals: the kept front stays spread out). Each
    iteration removes the member with the smallest crowding (lowest index on ties) and updates
    only the rows whose ``k`` nearest included it, so an iteration costs ``O(M k)``.
    Holds the ``[M, M]`` distance matrix of the candidates.

    Args:
      descriptors: ``[M, d]``.
      mask: ``[M]`` bool, the candidates.
      n_keep: how many candidates survive (static).
      k: neighbours in the crowding measure (static).
      protect: optional ``[M]`` bool, candidates removed only once no other candidate is left
        (the per-objective extremes in :func:`truncate`).
      first: optional ``[M]`` bool, candidates removed (most crowded first) before all others
        (the epsilon-dominated front members in :func:`truncate`).

    Returns:
      ``[M]`` bool, the surviving candidates (all of ``mask`` when it has at most ``n_keep``).
    """
    m = descriptors.shape[0]
    # rows recomputed after a removal: few (2k + 2) usually, up to 8k, else all. Measured at
    # M = 600 -> 300, k = 3: one tier of 24 rows 16 ms; 8 rows 8 ms but 43 ms with 10-D
    # descriptors (more fall-backs to all rows); two tiers 8 / 24 are fast in both
    n_small, n_large = min(m, 2 * k + 2), min(m, 8 * k)
    protect = jnp.zeros(m, bool) if protect is None else protect
    first = jnp.zeros(m, bool) if first is None else first

    def stats(sq, alive):
        total, count, kth = _k_smallest(jnp.where(alive[None], sq, jnp.inf), k)
        return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.inf), kth

    def prune(alive):
        # squared distances stay constant; the alive mask hides the removed columns (updating
        # the matrix in the loop would copy it every iteration)
        pair = alive[:, None] & alive[None] & ~jnp.eye(m, dtype=bool)
        sq = jnp.where(pair, _sq_distance(descriptors, descriptors), jnp.inf)

        def body(carry):
            alive, crowd, kth = carry
            cand = alive & ~protect
            cand = jnp.where(cand.any(), cand, alive)
            cand = jnp.where((cand & first).any(), cand & first, cand)
            victim = jnp.argmin(jnp.where(cand, crowd, jnp.inf))
            victim = jnp.where(cand[victim], victim, jnp.argmax(cand))  # all-inf guard
            alive = alive.at[victim].set(False)
            affected = alive & (sq[victim] <= kth)  # sq is symmetric: row = column

            def some(size):
                def update():
                    rows = jnp.nonzero(affected, size=size, fill_value=victim)[0]
                    c, t = stats(sq[rows], alive)
                    return crowd.at[rows].set(c), kth.at[rows].set(t)

                return update

            n_aff = affected.sum()
            branch = jnp.where(n_aff <= n_small, 0, jnp.where(n_aff <= n_large, 1, 2))
            crowd, kth = lax.switch(
                branch, [some(n_small), some(n_large), lambda: stats(sq, alive)]
            )
            return alive, crowd, kth

        carry = (alive, *stats(sq, alive))
        return lax.while_loop(lambda c: c[0].sum() > n_keep, body, carry)[0]

    return lax.cond(mask.sum() > n_keep, prune, lambda a: a, mask)


@functools.partial(
    jax.jit,
    static_argnames=("n_keep", "k", "k_tiebreak", "keep_extremes", "tiebreak_space", "epsilon"),
)
def truncate(
    objectives: jax.Array,
    descriptors: jax.Array,
    constraints: jax.Array | None,
    n_keep: int,
    *,
    k: int = 3,
    k_tiebreak: int | None = None,
    keep_extremes: bool = True,
    tiebreak_space: str = "descriptors",
    epsilon: float = 0.0,
):
    """Indices of the ``n_keep`` survivors of an augmented population (paper "Culling").

    Order of survival:

    1. valid feasible non-dominated rows (``+inf`` fitness), thinned by
       :func:`prune_most_crowded` when there are more than ``n_keep``. With ``keep_extremes`` the
       front member with the lowest value of each objective is pruned last (the ends of the
       front stay, as NSGA-II's infinite crowding distance keeps them). ``tiebreak_space`` is the
       space of that crowding, ``"descriptors"`` or ``"objectives"``. With ``epsilon > 0`` the
       front members that another one epsilon-dominates (``f_j <= f_i + epsilon * range`` in
       every objective, ``range`` the front's extent per objective, computed once on the
       candidates) are pruned first: this removes the dominance-resistant points that a clamped
       variable leaves on a face of the front;
    2. valid feasible dominated rows by decreasing competition fitness;
    3. valid infeasible rows by increasing violation;
    4. rows with a non-finite objective, descriptor or constraint.

    A non-dominated feasible row is therefore never dropped while the front fits in ``n_keep``.

    Args:
      objectives: ``[M, m]`` minimised; descriptors: ``[M, d]``; constraints: ``[M]`` or None.
      n_keep: number of survivors (static, ``<= M``).

    Returns:
      ``(kept [n_keep] int, fitness [M])``: survivor indices in survival order and the
      competition fitness of every row.
    """
    _check(objectives, descriptors, constraints, k)
    if not (isinstance(n_keep, int) and 1 <= n_keep <= objectives.shape[0]):
        raise ValueError(f"n_keep must be an integer in [1, {objectives.shape[0]}], got {n_keep!r}")
    f, d, v, ok = _prepare(objectives, descriptors, constraints)
    fitness = _fitness(f, d, v, ok, k)
    front = ok & (v == 0) & jnp.isinf(fitness)
    protect = None
    if keep_extremes:
        ends = jnp.argmin(jnp.where(front[:, None], f, jnp.inf), axis=0)  # [m], lowest index
        protect = jnp.zeros(f.shape[0], bool).at[ends].set(True) & front
    if tiebreak_space not in ("descriptors", "objectives"):
        raise ValueError(
            f"tiebreak_space must be 'descriptors' or 'objectives', got {tiebreak_space!r}"
        )
    first = None
    if epsilon > 0:
        lo = jnp.where(front[:, None], f, jnp.inf).min(0)
        hi = jnp.where(front[:, None], f, -jnp.inf).max(0)
        tol = epsilon * jnp.maximum(hi - lo, 0)
        # out[i, j]: front member j epsilon-dominates front member i (dense [M, M], M = 2N)
        eps_dom = jnp.all(f[None] <= f[:, None] + tol, -1) & ~jnp.eye(f.shape[0], dtype=bool)
        eps_dom = eps_dom & front[None] & front[:, None]
        # mutual epsilon-dominance (near-duplicates) is left to the crowding
        first = (eps_dom & ~eps_dom.T).any(-1)
    kept_front = prune_most_crowded(
        d if tiebreak_space == "descriptors" else f,
        front,
        n_keep,
        k=k if k_tiebreak is None else k_tiebreak,
        protect=protect,
        first=first,
    )
    tier = jnp.select(
        [kept_front, front, ok & (v == 0), ok],
        [0, 4, 1, 2],
        3,
    )
    order = jnp.lexsort((-fitness, jnp.where(tier == 2, v, 0), tier))
    return order[:n_keep], fitness
