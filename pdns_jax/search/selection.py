"""Parent selection of Pareto Dominated Novelty Search (paper section 3, "Selection").

Tournament of size ``kappa`` in objective space with 1-step Pareto dominance: ``kappa`` members
are drawn uniformly with replacement; the winners are the members that no other member of the
same tournament dominates, and one winner is drawn uniformly. Dominance is the
constraint-domination of :mod:`pdns_jax.search.competition` (non-finite rows are the worst, smaller
violation first, then Pareto dominance), so an infeasible or NaN member never beats a feasible
one. Within a finite tournament some member is always undominated, so the paper's "otherwise one
is chosen at random" is the case where no member dominates another: all of them are winners.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from pdns_jax.search.competition import _dominated_by, _prepare


@functools.partial(jax.jit, static_argnames=("n_select", "kappa"))
def tournament(
    key: jax.Array,
    objectives: jax.Array,
    constraints: jax.Array | None = None,
    *,
    n_select: int,
    kappa: int = 2,
) -> jax.Array:
    """Indices ``[n_select]`` (int32) of the selected parents.

    Args:
      key: PRNG key.
      objectives: ``[N, m]``, minimised.
      constraints: ``[N]`` constraint values (feasible when ``<= 0``) or ``None``.
      n_select: number of tournaments (static).
      kappa: tournament size (static, ``>= 1``); ``kappa = 1`` is uniform random selection.
    """
    if objectives.ndim != 2:
        raise ValueError(f"objectives must be [N, m], got shape {objectives.shape}")
    if not (isinstance(kappa, int) and kappa >= 1):
        raise ValueError(f"kappa must be an integer >= 1, got {kappa!r}")
    if not (isinstance(n_select, int) and n_select >= 1):
        raise ValueError(f"n_select must be an integer >= 1, got {n_select!r}")
    n = objectives.shape[0]
    if constraints is not None and constraints.shape != (n,):
        raise ValueError(f"constraints must have shape [{n}], got {constraints.shape}")
    f, _, v, ok = _prepare(objectives, jnp.zeros((n, 1)), constraints)
    k_draw, k_pick = jax.random.split(key)
    members = jax.random.randint(k_draw, (n_select, kappa), 0, n)

    def one(idx):
        dom = _dominated_by(f[idx], v[idx], ok[idx], f[idx], v[idx], ok[idx])  # [kappa, kappa]
        return ~dom.any(-1)

    winners = jax.vmap(one)(members)
    score = jnp.where(winners, jax.random.uniform(k_pick, winners.shape), -1.0)
    return jnp.take_along_axis(members, score.argmax(-1)[:, None], 1)[:, 0].astype(jnp.int32)
