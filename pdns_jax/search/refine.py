"""Gradient-assisted variation (optional, off by default): a few Adam steps on each offspring.

The rasterisation and the linear FEM are differentiable, so an offspring's continuous genes —
positions and thickness weights of its alive free nodes — can descend a scalarised objective
before evaluation: ``f / |f(uniform design)| + penalty * max(V - V*, 0)**2``. Distance weights
and the alive mask (which change the graph discretely) and the boundary-condition nodes are left
alone; genes are clipped to [0, 1] after each step. Moving nodes can switch edges on and off
(the edge rule is a threshold), so the loss is not smooth along the path: the best iterate seen
is returned, never one worse than the offspring itself. Each step costs one FEM solve and its
adjoint per offspring.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from fem_jax import linear
from pdns_jax.design.genotype import Population

_CONTINUOUS = np.array([True, True, False, True])  # x, y, w_d (no), w_th


def scalarised_loss(task, penalty: float = 10.0):
    """``loss(nodes [n_max, 4], alive [n_max]) -> scalar`` for one design of ``task``."""
    problem = task.problem
    scale = float(jnp.abs(linear.objective(problem, jnp.full(problem.mesh.shape,
                                                               problem.volfrac)))) + 1e-30

    def loss(nodes, alive):
        _, rho = task.design(nodes, alive)
        value = linear.objective(problem, rho)
        excess = jnp.maximum(linear.volume_fraction(problem, rho) - problem.volfrac, 0.0)
        return value / scale + penalty * excess**2

    return loss


def gradient_refiner(task, steps: int, learning_rate: float, penalty: float = 10.0):
    """``refine(population) -> population``: ``steps`` Adam steps on every design (batched);
    each design comes back as the best of its ``steps + 1`` iterates."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    loss = scalarised_loss(task, penalty)
    opt = optax.adam(learning_rate)
    free = ~np.asarray(task.space.fixed_mask)

    def one(nodes, alive):
        mask = (alive & free)[:, None] & _CONTINUOUS[None, :]

        def body(carry, _):
            x, opt_state, best_x, best = carry
            value, grad = jax.value_and_grad(loss)(x, alive)
            better = jnp.isfinite(value) & (value < best)
            best_x = jnp.where(better, x, best_x)
            best = jnp.where(better, value, best)
            grad = jnp.where(mask & jnp.isfinite(grad), grad, 0.0)
            updates, opt_state = opt.update(grad, opt_state, x)
            x = jnp.clip(optax.apply_updates(x, updates), 0.0, 1.0)
            return (x, opt_state, best_x, best), None

        init = (nodes, opt.init(nodes), nodes, jnp.asarray(jnp.inf, nodes.dtype))
        (x, _, best_x, best), _ = jax.lax.scan(body, init, None, length=steps)
        last = loss(x, alive)
        return jnp.where(jnp.isfinite(last) & (last < best), x, best_x)

    def refine(population: Population) -> Population:
        return population._replace(nodes=jax.vmap(one)(population.nodes, population.alive))

    return refine
