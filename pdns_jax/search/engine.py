"""Pareto Dominated Novelty Search as pure functions over an :class:`EngineState` pytree.

One generation (paper section 3, Fig. 2A): tournament selection of ``n_offspring`` parents,
variation, evaluation, competition fitness of the augmented population (parents + offspring),
truncation back to ``pop_size`` (:func:`pdns_jax.search.competition.truncate`).

The genotype is any pytree whose leaves have the population as leading axis (a
:class:`~pdns_jax.design.genotype.Population` or a ``[N, n_var]`` array); an evaluation function
maps a batch of genotypes to ``(objectives [n, m], descriptors [n, d], constraints [n] or None)``
(objectives minimised, feasible when ``constraints <= 0``). When it is a JAX function the whole
generation jit-compiles and :func:`run` scans over generations without recompiling.

Example::

    engine = PDNS(pop_size=100, variation=real_variation(xl, xu))
    state = engine.init(jax.random.key(0), x0, evaluate)
    state, log = engine.run(state, evaluate, n_generations=250)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pdns_jax.search.competition import truncate
from pdns_jax.search.selection import tournament

Evaluate = Callable[[Any], tuple]


class EngineState(NamedTuple):
    """State of a run; a plain pytree of arrays (checkpointable as is).

    Attributes:
      genotypes: pytree, leading axis ``pop_size``.
      objectives: ``[N, m]`` minimised; descriptors: ``[N, d]``; constraints: ``[N]``
        (0 when the problem has none).
      fitness: ``[N]`` competition fitness of the survivors, computed in the last augmented
        population (``+inf`` on the non-dominated front).
      key: raw ``uint32 [2]`` PRNG key data (``jax.random.key_data``) for the next generation.
      generation: int32 scalar, generations done; n_evals: int64 scalar, evaluations done.
    """

    genotypes: Any
    objectives: jax.Array
    descriptors: jax.Array
    constraints: jax.Array
    fitness: jax.Array
    key: jax.Array
    generation: jax.Array
    n_evals: jax.Array


def _key_data(key):
    """Raw ``uint32`` data of a typed key (``jax.random.key``) or of a legacy ``PRNGKey``."""
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jax.random.key_data(key)
    return jnp.asarray(key, jnp.uint32)


def _wrap(key_data):
    return jax.random.wrap_key_data(key_data)


def _unpack(out, n):
    """Check an evaluation's output ``(objectives, descriptors[, constraints])``."""
    if not isinstance(out, tuple) or len(out) not in (2, 3):
        raise ValueError("evaluate must return (objectives, descriptors[, constraints])")
    f, d = jnp.asarray(out[0]), jnp.asarray(out[1])
    g = out[2] if len(out) == 3 else None
    g = jnp.zeros(n, f.dtype) if g is None else jnp.asarray(g, f.dtype)
    if f.ndim != 2 or f.shape[0] != n:
        raise ValueError(f"objectives must be [{n}, m], got shape {f.shape}")
    if d.ndim != 2 or d.shape[0] != n:
        raise ValueError(f"descriptors must be [{n}, d], got shape {d.shape}")
    if g.shape != (n,):
        raise ValueError(f"constraints must be [{n}], got shape {g.shape}")
    return f, d, g


def _size(tree):
    return jax.tree_util.tree_leaves(tree)[0].shape[0]


@dataclasses.dataclass(frozen=True)
class PDNS:
    """Static configuration of Pareto Dominated Novelty Search (hashable; close over it in jit).

    Attributes:
      pop_size: ``N``, survivors per generation.
      variation: ``(key, parents [n, ...]) -> offspring [n, ...]``
        (:func:`pdns_jax.search.operators.graph_variation`,
        :func:`pdns_jax.search.operators.real_variation`).
      n_offspring: offspring per generation (default ``pop_size``).
      k: neighbours in the competition fitness (paper eq. 3).
      kappa: tournament size.
      k_tiebreak: neighbours in the crowding tie-break on an over-full front (default ``k``).
      keep_extremes: prune the per-objective best front members last (see ``truncate``).
      tiebreak_space: ``"descriptors"`` or ``"objectives"``, where the over-full front is thinned.
      epsilon: relative epsilon-dominance step of that thinning (0: off; see ``truncate``).
    """

    pop_size: int
    variation: Callable
    n_offspring: int | None = None
    k: int = 3
    kappa: int = 2
    k_tiebreak: int | None = None
    keep_extremes: bool = True
    tiebreak_space: str = "descriptors"
    epsilon: float = 0.0

    def __post_init__(self):
        for name in ("pop_size", "k", "kappa"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"PDNS: {name} must be an integer >= 1, got {v!r}")
        if self.tiebreak_space not in ("descriptors", "objectives"):
            raise ValueError(
                f"PDNS: tiebreak_space must be 'descriptors' or 'objectives', "
                f"got {self.tiebreak_space!r}"
            )
        for name in ("n_offspring", "k_tiebreak"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and v >= 1):
                raise ValueError(f"PDNS: {name} must be None or an integer >= 1, got {v!r}")

    @property
    def lam(self) -> int:
        return self.pop_size if self.n_offspring is None else self.n_offspring

    def init(self, key: jax.Array, genotypes: Any, evaluate: Evaluate) -> EngineState:
        """Evaluate the initial genotypes (leading axis >= ``pop_size``) and keep ``pop_size``."""
        n = _size(genotypes)
        if n < self.pop_size:
            raise ValueError(f"need at least pop_size={self.pop_size} initial genotypes, got {n}")
        f, d, g = _unpack(evaluate(genotypes), n)
        return self.init_evaluated(key, genotypes, f, d, g)

    def _truncate(self, f, d, g):
        """Survivor indices ``[pop_size]`` and competition fitness of all rows."""
        return truncate(f, d, g, self.pop_size, k=self.k, k_tiebreak=self.k_tiebreak,
                        keep_extremes=self.keep_extremes, tiebreak_space=self.tiebreak_space,
                        epsilon=self.epsilon)

    def init_evaluated(self, key, genotypes, objectives, descriptors, constraints=None):
        """:meth:`init` from genotypes that are already evaluated (the first truncation only)."""
        n = _size(genotypes)
        f, d, g = _unpack((objectives, descriptors, constraints), n)
        kept, fitness = self._truncate(f, d, g)
        return EngineState(
            genotypes=jax.tree_util.tree_map(lambda t: t[kept], genotypes),
            objectives=f[kept],
            descriptors=d[kept],
            constraints=g[kept],
            fitness=fitness[kept],
            key=_key_data(key),
            generation=jnp.zeros((), jnp.int32),
            n_evals=jnp.asarray(n, jnp.int64),
        )

    def ask(self, key: jax.Array, state: EngineState) -> Any:
        """``n_offspring`` offspring: tournament selection then variation."""
        k_sel, k_var = jax.random.split(key)
        parents = tournament(
            k_sel, state.objectives, state.constraints, n_select=self.lam, kappa=self.kappa
        )
        chosen = jax.tree_util.tree_map(lambda t: t[parents], state.genotypes)
        return self.variation(k_var, chosen)

    def tell(self, state, offspring, objectives, descriptors, constraints=None) -> EngineState:
        """Truncate parents + evaluated offspring to ``pop_size`` by competition fitness."""
        n_off = _size(offspring)
        f, d, g = _unpack((objectives, descriptors, constraints), n_off)
        if f.shape[1] != state.objectives.shape[1] or d.shape[1] != state.descriptors.shape[1]:
            raise ValueError(
                f"offspring objectives/descriptors widths {f.shape[1]}/{d.shape[1]} differ from "
                f"the population's {state.objectives.shape[1]}/{state.descriptors.shape[1]}"
            )
        cat = lambda a, b: jnp.concatenate([a, b.astype(a.dtype)])  # noqa: E731
        geno = jax.tree_util.tree_map(cat, state.genotypes, offspring)
        f, d, g = cat(state.objectives, f), cat(state.descriptors, d), cat(state.constraints, g)
        kept, fitness = self._truncate(f, d, g)
        return state._replace(
            genotypes=jax.tree_util.tree_map(lambda t: t[kept], geno),
            objectives=f[kept],
            descriptors=d[kept],
            constraints=g[kept],
            fitness=fitness[kept],
            generation=state.generation + 1,
            n_evals=state.n_evals + n_off,
        )

    def step(self, state: EngineState, evaluate: Evaluate) -> tuple[EngineState, dict]:
        """One generation with the state's key; returns ``(state, cheap metrics)``.

        Jittable when ``evaluate`` is a JAX function; the key is split inside, so the same state
        gives the same generation.
        """
        key, k_ask = jax.random.split(_wrap(state.key))
        offspring = self.ask(k_ask, state)
        out = evaluate(offspring)
        state = self.tell(
            state._replace(key=jax.random.key_data(key)), offspring, *_unpack(out, _size(offspring))
        )
        return state, generation_metrics(state)

    def run(
        self,
        state: EngineState,
        evaluate: Evaluate,
        n_generations: int,
        *,
        log_every: int | None = None,
        callback: Callable[[EngineState, dict], None] | None = None,
        scan: bool = True,
        jit: bool = True,
    ) -> tuple[EngineState, dict]:
        """Run ``n_generations``; returns the final state and the stacked per-generation metrics.

        With ``scan=True`` blocks of ``log_every`` generations run inside one jitted
        ``lax.scan`` (``evaluate`` must be a JAX function); with ``scan=False`` a Python loop calls
        :meth:`step`, jitted unless ``jit=False`` (for an evaluation that cannot be traced; then
        only selection, variation and truncation run compiled). ``callback(state, metrics)``
        runs on the host after each block (progress, costly metrics, checkpoints). The compiled
        functions are cached per ``(engine, evaluate)``: pass the same ``evaluate`` object to
        reuse them.
        """
        if not (isinstance(n_generations, int) and n_generations >= 0):
            raise ValueError(f"n_generations must be an integer >= 0, got {n_generations!r}")
        block = n_generations if log_every is None else log_every
        if not (isinstance(block, int) and block >= 1) and n_generations:
            raise ValueError(f"log_every must be an integer >= 1, got {log_every!r}")
        logs = []
        if scan:
            scanned = _scanner(self, evaluate)
        else:
            stepped = _stepper(self, evaluate) if jit else (lambda s: self.step(s, evaluate))
        done = 0
        while done < n_generations:
            n = min(block, n_generations - done)
            if scan:
                state, m = scanned(state, n)
            else:
                ms = []
                for _ in range(n):
                    state, mi = stepped(state)
                    ms.append(mi)
                m = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ms)
            logs.append(m)
            done += n
            if callback is not None:
                callback(state, m)
        if not logs:
            return state, {}
        return state, jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *logs)


_CACHE: dict = {}


def _scanner(engine, evaluate):
    """Jitted ``(state, n) -> (state, metrics)`` scanning ``n`` (static) generations; cached."""
    key = ("scan", engine, evaluate)
    if key not in _CACHE:

        def many(state, n):
            return jax.lax.scan(lambda s, _: engine.step(s, evaluate), state, None, length=n)

        _CACHE[key] = jax.jit(many, static_argnums=1)
    return _CACHE[key]


def _stepper(engine, evaluate):
    key = ("step", engine, evaluate)
    if key not in _CACHE:
        _CACHE[key] = jax.jit(lambda s: engine.step(s, evaluate))
    return _CACHE[key]


def front_mask(state: EngineState) -> jax.Array:
    """``[N]`` bool: feasible, finite survivors that nothing in the last augmented set dominates."""
    ok = jnp.isfinite(state.objectives).all(-1) & (state.constraints <= 0)
    return ok & jnp.isinf(state.fitness)


def generation_metrics(state: EngineState) -> dict:
    """Cheap per-generation figures, safe inside ``lax.scan``.

    ``n_front`` (size of the feasible non-dominated set), ``n_feasible``, ``mean_fitness``
    (mean of the finite competition fitness values, NaN-free: 0 when none is finite),
    ``generation`` and ``n_evals``.
    """
    finite = jnp.isfinite(state.fitness)
    mean_fit = jnp.where(finite, state.fitness, 0).sum() / jnp.maximum(finite.sum(), 1)
    return {
        "generation": state.generation,
        "n_evals": state.n_evals,
        "n_front": front_mask(state).sum(),
        "n_feasible": (jnp.isfinite(state.objectives).all(-1) & (state.constraints <= 0)).sum(),
        "mean_fitness": mean_fit,
    }


def as_numpy(tree):
    """Host copy of a pytree of arrays (for logging and checkpoints)."""
    return jax.tree_util.tree_map(np.asarray, tree)
