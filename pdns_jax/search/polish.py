"""Polish of finished structural designs: projected gradient descent on their continuous genes.

PDNS finds a design's topology (which nodes exist, which beams the edge rule draws between
them); the polish then tunes its geometry, like a geometry-projection method: Adam descends the
task's objective in the positions and thickness weights of the free alive nodes (the
rasterisation and the linear FEM are differentiable), with the gradient projected onto the
volume constraint's tangent, and after every step the thickness weights are scaled by one
common factor, found by bisection, so that the volume fraction stays within the limit (at it,
for compliance problems). The loss is the objective itself, with no penalty weight to tune,
and every iterate is a design of the same genotype space, decoded by the same edge rule.

The beams are kept within a round: a node whose move would switch one of its beams on or off
(its distance to a neighbour crossing the edge rule's threshold) stays where it was for that
step, so the objective is smooth along the path (evolved designs sit close to such
thresholds; letting them switch made the compliance jump a hundredfold on the first step).
Between rounds, nodes thinned to (nearly) nothing are removed with their beams. The best sound
iterate (feasible as the task's constraint says) is returned, never one worse than the input.
Each step costs one FEM solve and its adjoint per design.

Unlike :mod:`pdns_jax.search.refine` (a few steps on every offspring, inside the search), the polish
runs many steps on a few finished designs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from fem_jax import linear
from pdns_jax.design.graph import adjacency, decode_graph
from pdns_jax.design.phenotype import rasterise

__all__ = ["polisher"]


def _measures(task, nodes, alive):
    """``(objective, sound)`` of one design; ``sound``: feasible by the task's own constraint
    (:meth:`~pdns_jax.tasks.structural.StructuralTask.constraint`)."""
    graph = decode_graph(nodes, alive, task.space)
    rho, overflow = rasterise(graph, task.rasteriser)
    value, status, _ = linear.evaluate(task.problem, rho)
    volume = linear.volume_fraction(task.problem, rho)
    return value, task.constraint(graph.adjacency, volume, status, overflow) <= 0


def polisher(task, steps: int, learning_rate: float = 0.01, bisections: int = 20,
             rounds: int = 1, prune_below: float = 0.05):
    """``polish(nodes [B, n_max, 4], alive [B, n_max]) -> (nodes [B, n_max, 4], alive [B,
    n_max], objective [B], sound [B], path [B, rounds * steps])``: ``rounds`` of ``steps``
    projected Adam steps on each design of a structural task
    (:class:`pdns_jax.tasks.structural.StructuralTask`), batched with ``vmap``; jittable.

    Between rounds the free nodes the descent thinned below ``prune_below`` (``w_th``) are
    removed, with their beams (a node's beams keep half its neighbours' thickness however thin
    it gets, so the descent alone cannot take them away), and the next round starts from the
    best design so far without them. Each design comes back as its best sound iterate over all
    rounds (the input when none is better; ``sound`` is false when neither the input nor any
    iterate is sound) with that iterate's objective; ``path`` holds every iterate's objective
    (NaN where the iterate is not sound).

    ``learning_rate`` is Adam's first step in gene units (positions in fractions of the
    domain), decayed to a tenth over each round (cosine schedule). The volume projection
    scales the free alive nodes' ``w_th`` by one factor (each clipped to 1), found to
    ``2**-bisections`` of its range: the largest factor in [0, 1] within the volume limit,
    and for compliance problems, where material never hurts, the largest in [0, 8], so that
    a design below the limit (after pruning, say) is filled up to it.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate must be > 0, got {learning_rate}")
    if bisections < 1:
        raise ValueError(f"bisections must be >= 1, got {bisections}")
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    if not 0.0 <= prune_below < 1.0:
        raise ValueError(f"prune_below must lie in [0, 1), got {prune_below}")
    problem, space = task.problem, task.space
    free = ~np.asarray(space.fixed_mask)
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.1))
    top = 8.0 if problem.kind == "compliance" else 1.0

    def volume(nodes, alive):
        return linear.volume_fraction(problem, task.design(nodes, alive)[1])

    def project(nodes, alive):
        movable = alive & free

        def scaled(s):
            w = jnp.minimum(s * nodes[:, 3], 1.0)
            return nodes.at[:, 3].set(jnp.where(movable, w, nodes[:, 3]))

        def halve(bounds, _):
            lo, hi = bounds
            mid = 0.5 * (lo + hi)
            ok = volume(scaled(mid), alive) <= problem.volfrac
            return (jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)), None

        one = jnp.ones((), nodes.dtype)
        (lo, _), _ = jax.lax.scan(halve, (0.0 * one, top * one), None, length=bisections)
        best = jnp.where(volume(scaled(top * one), alive) <= problem.volfrac, top * one, lo)
        if top == 1.0:  # never scale a design already within the limit
            best = jnp.where(volume(nodes, alive) <= problem.volfrac, one, best)
        return scaled(best)

    def keep_edges(old, new, alive, edges):
        """``new`` with the positions of nodes whose edges would change reset to ``old``."""
        def changed(x):
            now = adjacency(x, alive, d_max=space.d_max, extent=space.extent)
            return jnp.any(now != edges, axis=1)

        def reset(x, _):
            return x.at[:, :2].set(jnp.where(changed(x)[:, None], old[:, :2], x[:, :2])), None

        x, _ = jax.lax.scan(reset, new, None, length=3)
        return jnp.where(jnp.any(changed(x)), x.at[:, :2].set(old[:, :2]), x)

    def descend(nodes, alive, best):
        """One round of ``steps`` from ``nodes``; ``best = (nodes, alive, value, ok)`` so far."""
        edges = adjacency(nodes, alive, d_max=space.d_max, extent=space.extent)
        mask = (alive & free)[:, None] & np.array([True, True, False, True])[None, :]
        scale = jnp.abs(jnp.where(best[3], best[2], 1.0)) + 1e-30

        def loss(x):
            value, sound = _measures(task, x, alive)
            return value / scale, (value, sound)

        def keep(best, x, value, sound):
            better = sound & jnp.isfinite(value) & (~best[3] | (value < best[2]))
            return (jnp.where(better, x, best[0]), jnp.where(better, alive, best[1]),
                    jnp.where(better, value, best[2]), best[3] | better)

        def body(carry, _):
            x, opt_state, best = carry
            (_, (value, sound)), grad = jax.value_and_grad(loss, has_aux=True)(x)
            best = keep(best, x, value, sound)
            grad = jnp.where(mask & jnp.isfinite(grad), grad, 0.0)
            normal = jnp.where(mask, jax.grad(volume)(x, alive), 0.0)
            grad = grad - jnp.vdot(grad, normal) / (jnp.vdot(normal, normal) + 1e-30) * normal
            updates, opt_state = opt.update(grad, opt_state, x)
            moved = keep_edges(x, jnp.clip(optax.apply_updates(x, updates), 0.0, 1.0), alive,
                               edges)
            return (project(moved, alive), opt_state, best), jnp.where(sound, value, jnp.nan)

        start = project(nodes, alive)
        (x, _, best), path = jax.lax.scan(body, (start, opt.init(start), best), None,
                                          length=steps)
        return keep(best, x, *_measures(task, x, alive)), path

    def one(nodes, alive):
        value, sound = _measures(task, nodes, alive)

        def round_(best, _):
            pruned = best[1] & ~(free & (best[0][:, 3] < prune_below))
            return descend(best[0], pruned, best)

        best, path = descend(nodes, alive, (nodes, alive, value, sound))
        if rounds > 1:
            best, more = jax.lax.scan(round_, best, None, length=rounds - 1)
            path = jnp.concatenate([path, more.reshape(-1)])
        return best[0], best[1], best[2], best[3], path

    def polish(nodes, alive):
        return jax.vmap(one)(nodes, alive)

    return polish
