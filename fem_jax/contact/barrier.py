"""IPC primitives in 2D: clamped log barrier, point-segment distance, friction mollifier.

Conventions follow ipc-toolkit (Li et al. 2020, "Incremental Potential Contact"), so that the
tests can hold every function against ``ipctk``:

* distances are **squared**: the barrier of a pair is ``b(d^2, dhat^2)`` with
  ``b(x, xh) = -(x - xh)^2 ln(x / xh)`` for ``0 < x < xh`` and 0 beyond; ``b`` is C^2 at
  ``x = xh`` and ``+inf`` at contact (``x <= 0``);
* the point-segment distance uses the clamped segment parameter, so a point beyond an end is
  measured to that end (ipctk's point-point case);
* friction is IPC's lagged smoothed Coulomb law: ``D = mu lambda f0(|u_T|)`` with the
  mollifier ``f0(y) = -y^3 / (3 eps^2) + y^2 / eps + eps / 3`` for ``y < eps`` and ``y`` beyond
  (``f0' = f1 = 2 y / eps - y^2 / eps^2``, then 1), ``u_T`` the tangential displacement of the
  contact point over the load step and ``eps`` (mm) the sliding threshold.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["barrier", "point_segment_sq_distance", "segment_pair_sq_distances",
           "segment_parameter", "friction_f0", "friction_f1"]


def barrier(x, xh):
    """Clamped log barrier ``b(x, xh)`` on squared distances ``x`` (mm^2), ``xh = dhat^2``.

    Returns mm^4: ``-(x - xh)^2 ln(x / xh)`` for ``0 < x < xh``, ``0`` for ``x >= xh`` and
    ``+inf`` for ``x <= 0``. Safe under autodiff (no NaN gradients on either side).
    """
    inside = (x > 0) & (x < xh)
    xs = jnp.where(inside, x, 0.5 * xh)  # a harmless value where the branch is not taken
    val = -((xs - xh) ** 2) * jnp.log(xs / xh)
    return jnp.where(inside, val, jnp.where(x <= 0, jnp.inf, 0.0))


def segment_parameter(p, a, b):
    """Clamped parameter ``t`` in [0, 1] of the point of segment ``[a, b]`` closest to ``p``
    (points ``[..., 2]``, broadcasting over the leading axes)."""
    ab = b - a
    den = jnp.sum(ab * ab, axis=-1)
    t = jnp.sum((p - a) * ab, axis=-1) / jnp.where(den > 0, den, 1.0)
    return jnp.clip(jnp.where(den > 0, t, 0.0), 0.0, 1.0)


def point_segment_sq_distance(p, a, b):
    """Squared distance (mm^2) from points ``p [..., 2]`` to segments ``[a, b]`` (clamped;
    broadcasting over the leading axes)."""
    t = segment_parameter(p, a, b)[..., None]
    r = p - (a + t * (b - a))
    return jnp.sum(r * r, axis=-1)


def segment_pair_sq_distances(ga, gb, oa, ob):
    """Squared distances (mm^2) of the four point-segment pairs of segments ``[ga, gb]`` and
    ``[oa, ob]`` (ends of the first against the second, then the reverse), ``[..., 4]``
    (broadcasting)."""
    return jnp.stack([point_segment_sq_distance(ga, oa, ob),
                      point_segment_sq_distance(gb, oa, ob),
                      point_segment_sq_distance(oa, ga, gb),
                      point_segment_sq_distance(ob, ga, gb)], axis=-1)


def friction_f0(y, eps):
    """IPC's friction mollifier ``f0(y)`` (mm) for ``y = |u_T| >= 0`` and threshold ``eps``."""
    ys = jnp.minimum(y, eps)
    smooth = -(ys ** 3) / (3.0 * eps ** 2) + ys ** 2 / eps + eps / 3.0
    return jnp.where(y < eps, smooth, y)


def friction_f1(y, eps):
    """``f1 = f0'`` in [0, 1]: the fraction of ``mu lambda`` a contact sliding by ``y`` resists."""
    ys = jnp.minimum(y, eps)
    return jnp.where(y < eps, 2.0 * ys / eps - ys ** 2 / eps ** 2, 1.0)
