"""Standard multi-objective test problems as JAX functions (minimised, variables in [0, 1]).

ZDT1 (Zitzler, Deb & Thiele 2000) and DTLZ2 (Deb, Thiele, Laumanns & Zitzler 2002), written as in
pymoo so results compare one to one. Each takes ``x [n, n_var]`` and returns ``[n, m]``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def zdt1(x):
    """ZDT1: ``f1 = x1``, ``g = 1 + 9 mean(x2..xn)``, ``f2 = g (1 - sqrt(f1 / g))``."""
    f1 = x[:, 0]
    g = 1.0 + 9.0 * x[:, 1:].mean(-1)
    return jnp.stack([f1, g * (1.0 - jnp.sqrt(f1 / g))], -1)


def zdt1_front(n: int = 1000) -> np.ndarray:
    """``[n, 2]`` points of the ZDT1 Pareto front ``f2 = 1 - sqrt(f1)``."""
    f1 = np.linspace(0, 1, n)
    return np.stack([f1, 1 - np.sqrt(f1)], 1)


def dtlz2(x, n_obj: int):
    """DTLZ2 with ``n_obj`` objectives: ``g = sum((x_M - 0.5)^2)`` over the last
    ``n_var - n_obj + 1`` variables; ``f_i = (1 + g) prod cos(x_j pi/2) [sin(x_{m-i} pi/2)]``."""
    xp, xm = x[:, : n_obj - 1], x[:, n_obj - 1 :]
    g = jnp.square(xm - 0.5).sum(-1)
    c = jnp.cos(0.5 * jnp.pi * xp)
    s = jnp.sin(0.5 * jnp.pi * xp)
    ones = jnp.ones_like(g)[:, None]
    # f_i = (1+g) * prod_{j < m-1-i} cos(x_j) * (sin(x_{m-1-i}) if i > 0)
    cum = jnp.concatenate([ones, jnp.cumprod(c, -1)], -1)  # cum[:, j] = prod_{l<j} cos
    cols = []
    for i in range(n_obj):  # m fixed objectives, unrolled at trace time
        j = n_obj - 1 - i
        term = cum[:, j]
        if i > 0:
            term = term * s[:, j]
        cols.append(term)
    return (1.0 + g)[:, None] * jnp.stack(cols, -1)


def dtlz2_optimal_hypervolume(n_obj: int, ref: float = 1.1) -> float:
    """Hypervolume of the DTLZ2 front (unit sphere octant) against ``(ref, ..., ref)``:
    ``ref**m - (volume of the unit ball in m dimensions) / 2**m``."""
    from math import gamma, pi

    return ref**n_obj - pi ** (n_obj / 2) / gamma(n_obj / 2 + 1) / 2**n_obj
