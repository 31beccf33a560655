"""Hook-shaped initial designs for the grasp task (``genotype.hooks``).

A hook is one chain of graph nodes from F to S through a point ``T`` on the symmetry wall
behind the objects, with two random bends on either side: ``F - A1 - B1 - T - B2 - A2 - S``
(one bend cannot take S around the large disc to a wall point behind it). The base pulls
along -x, so a finger whose tip rests on the wall at larger x than an object sweeps into it
during the pull, as the reference finger's tip pillar does. Uniform designs reach the small
disc and the pin only when they start next to them (docs/studies.md); a hook starts behind
them.

Geometry, all host-side (NumPy and Shapely, once per run):

* *Clear* is the design domain less everything within ``margin`` of what the admissible
  region leaves out (the objects, the band along the wall); the domain's own edges, where F
  and S sit, are not kept away from.
* ``T`` lies on the line ``margin / 4`` above the bottom of the clear part (the wall side),
  uniformly on the last stretch of that line, the one farthest from the base (behind every
  object on the wall; with no object there, anywhere along it).
* The bends are drawn uniformly over the domain: first ``B`` until ``B-T`` stays clear, then
  ``A`` until the polyline from F (S) through ``A`` and ``B`` to ``T`` stays clear (sampled
  every ``margin / 2``) and is at most half the length a chain of the design's nodes can link
  (:func:`path_population`).
* The nodes, their weights and jitter are :func:`~pdns_jax.design.genotype.path_population`'s,
  but for the node nearest ``T``, which moves onto it with half its distance weight.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import shapely

from pdns_jax.design.genotype import Population, path_population

__all__ = ["clear_region", "hook_population", "wall_stretch"]

_CANDIDATES = 256  # waypoints tried per design and side


def clear_region(space, region, margin: float):
    """The design domain of ``space`` less everything within ``margin`` (mm) of what
    ``region`` (the admissible region) leaves out of it."""
    xmin, xmax, ymin, ymax = space.bounds
    box = shapely.box(xmin, ymin, xmax, ymax)
    return box.difference(box.difference(region).buffer(margin))


def wall_stretch(clear, margin: float) -> tuple[float, float, float]:
    """``(x_lo, x_hi, y)`` (mm): the last stretch, farthest along +x, of ``clear`` on the line
    ``margin / 4`` above its bottom."""
    if clear.is_empty:
        raise ValueError(f"hooks: nothing of the admissible region is {margin} mm clear of "
                         "the objects")
    xmin, ymin, xmax, _ = clear.bounds
    y = ymin + 0.25 * margin
    cut = clear.intersection(shapely.LineString([(xmin - 1.0, y), (xmax + 1.0, y)]))
    pieces = [g for g in getattr(cut, "geoms", [cut]) if g.length > 0]
    if not pieces:
        raise ValueError("hooks: no stretch of the symmetry wall lies in the admissible region")
    last = max(pieces, key=lambda g: g.bounds[2])
    return last.bounds[0], last.bounds[2], y


def _clear_paths(clear, paths, margin, chunk: int = 16):
    """Bool ``[P, ...]`` whether each polyline ``paths [P, ..., K, 2]`` (mm) lies in ``clear``
    (sampled every ``margin / 2``; ``chunk`` designs at a time, to bound the memory), and its
    length ``[P, ...]`` (mm)."""
    a, b = paths[..., :-1, :], paths[..., 1:, :]
    seg = np.linalg.norm(b - a, axis=-1)
    t = np.linspace(0.0, 1.0, int(np.ceil(seg.max() / (0.5 * margin))) + 1)[:, None]
    inside = np.concatenate([
        shapely.intersects_xy(clear, *np.moveaxis(
            a[i:i + chunk, ..., None, :] + t * (b - a)[i:i + chunk, ..., None, :], -1, 0)
        ).all(axis=(-2, -1)) for i in range(0, paths.shape[0], chunk)])
    return inside, seg.sum(axis=-1)


def hook_population(key: jax.Array, task, pop_size: int, n_alive: int,
                    margin: float = 0.5) -> Population:
    """``pop_size`` hooks of ``n_alive`` free alive nodes on a grasp task's design space (module
    docstring); ``margin`` (mm) keeps the chains that far from the objects and the wall.

    Raises ``ValueError`` when a design finds no admissible waypoint among its candidates (the
    region leaves no path from F or S to the wall behind the objects)."""
    space = task.space
    xmin, xmax, ymin, ymax = space.bounds
    extent = np.array([xmax - xmin, ymax - ymin])
    origin = np.array([xmin, ymin])
    fixed = origin + np.asarray(space.fixed_array()[:2, :2]) * extent  # F, S (mm)
    reach = (n_alive + 1) * 0.5 * space.d_max * float(np.hypot(*extent))
    clear = clear_region(space, task.region, margin)
    shapely.prepare(clear)
    x_lo, x_hi, y_wall = wall_stretch(clear, margin)
    seed = np.asarray(jax.random.randint(key, (4,), 0, np.iinfo(np.int32).max))
    rng = np.random.default_rng(seed)
    target = np.stack([rng.uniform(x_lo, x_hi, pop_size), np.full(pop_size, y_wall)], axis=-1)
    rows = np.arange(pop_size)[:, None]
    shape = (pop_size, _CANDIDATES, 1, 2)

    def clear_of(paths, what):
        """Bool ``[P, M]``: which polylines ``[P, M, K, 2]`` are clear and at most half the
        linkable length; every design must have one."""
        ok, length = _clear_paths(clear, paths, margin)
        ok &= length <= 0.5 * reach
        if not ok.any(axis=1).all():
            raise ValueError(f"hooks: no path {what} around the objects to the wall behind "
                             f"them stays {margin} mm clear of them")
        return ok

    tgt = np.broadcast_to(target[:, None, None], shape)
    ways = []
    for side in (0, 1):  # F -> A1 -> B1 -> T, then T -> B2 -> A2 -> S
        b = origin + rng.uniform(size=shape) * extent
        b_ok = clear_of(np.concatenate([b, tgt], axis=-2), "to the wall")  # B sees T
        # Candidate m for A comes with a valid B of its design, each about equally often.
        shuffled = np.argsort(rng.uniform(size=b_ok.shape) + 2.0 * ~b_ok, axis=1)
        b = b[rows, shuffled[rows, np.arange(_CANDIDATES) % b_ok.sum(1, keepdims=True)]]
        a = origin + rng.uniform(size=shape) * extent
        end = np.broadcast_to(fixed[side], shape)
        a_ok = clear_of(np.concatenate([end, a, b, tgt], axis=-2), f"from {'FS'[side]}")
        first = np.argmax(a_ok, axis=1)[:, None]
        bends = np.concatenate([a[rows, first], b[rows, first]], axis=-2)[:, 0]  # [P, 2, 2]
        ways.append(bends if side == 0 else bends[:, ::-1])
    way_genes = (np.concatenate([ways[0], target[:, None], ways[1]], axis=1) - origin) / extent
    ends = np.tile(np.array([[[0, 1]]]), (pop_size, 1, 1))
    pop = path_population(jax.random.fold_in(key, 1), space, ends, way_genes[:, None], n_alive)
    # The node nearest T moves onto it, so that the tip reaches the wall (evenly spaced nodes
    # straddle T and their beam cuts the corner); half its distance weight links it to its
    # neighbours, now up to 1.5 spacings away along the chain.
    nodes, alive = np.array(pop.nodes), np.asarray(pop.alive)
    t_gene = (target - origin) / extent
    gap = np.linalg.norm((nodes[:, :, :2] - t_gene[:, None]) * extent, axis=-1)
    gap[:, : space.n_fixed] = np.inf
    gap[~alive] = np.inf
    tip = np.argmin(gap, axis=1)
    nodes[np.arange(pop_size), tip, :2] = t_gene
    nodes[np.arange(pop_size), tip, 2] *= 0.5
    return Population(jnp.asarray(nodes), pop.alive)
