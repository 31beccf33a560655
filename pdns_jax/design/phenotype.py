"""Topology phenotype on the fixed background mesh: anti-aliased element densities.

Each beam is a capsule (straight segment, round caps) of radius ``thickness / 2``. Each element
is split into ``s x s`` sub-cells; the fraction of a sub-cell a beam covers is computed in closed
form as if the beam were locally a straight slab: with ``d`` the distance from the sub-cell centre
to the beam's axis segment and the sub-cell's box projected on the direction from the axis (a
trapezoid of widths ``|n_x| hx`` and ``|n_y| hy``), the covered fraction is

    c(d, r) = F(r - d) - F(-r - d),   F = CDF of U(-a/2, a/2) + U(-b/2, b/2)  (piecewise quadratic).

This is exact for a straight beam crossing a rectangular cell at any angle, including beams
thinner than a cell, and smooth (C^1 in ``d`` and ``r``), so gradients reach positions and
widths. Beams are united by the maximum of their coverages per sub-cell (exact for one beam,
an underestimate where two beams share a cell at a joint), the sub-cells are averaged, and the
admissible region (clipping) multiplies in as its exact, precomputed area fraction. The residual
errors (joints, round caps) fall as ``1 / s**2``; see ``docs/benchmarks.md`` for measurements.
A tiled work list keeps the cost proportional to the material (see ``Rasteriser``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import shapely

from fem_jax.mesh import StructuredMesh
from pdns_jax.design.graph import Graph, decode_graph

_MIN_WIDTH = 1e-3  # projected-box widths are floored at this fraction of the element size


def admissible_fraction(mesh: StructuredMesh, region) -> np.ndarray:
    """Exact area fraction ``[nely, nelx]`` of each element inside the Shapely ``region``."""
    if region is None:
        return np.ones(mesh.shape)
    if not isinstance(region, shapely.Geometry):
        raise ValueError(f"region must be a Shapely geometry, got {type(region).__name__}")
    if region.is_empty or region.area <= 0:
        raise ValueError("the admissible region is empty (zero area)")
    c = mesh.centroids.reshape(-1, 2)
    boxes = shapely.box(c[:, 0] - mesh.hx / 2, c[:, 1] - mesh.hy / 2,
                        c[:, 0] + mesh.hx / 2, c[:, 1] + mesh.hy / 2)
    frac = shapely.area(shapely.intersection(boxes, region)) / (mesh.hx * mesh.hy)
    if not np.any(frac > 0):
        raise ValueError("the admissible region does not overlap the mesh")
    return np.clip(frac, 0.0, 1.0).reshape(mesh.shape)


@dataclasses.dataclass(frozen=True, eq=False)
class Rasteriser:
    """Static rasterisation setup: the background mesh, the admissible region, the work lists.

    Each element is sampled on ``subsamples x subsamples`` sub-cells, each anti-aliased in
    closed form (``beam_coverage``); beams are united per sub-cell by the maximum, and the
    sub-cells are averaged. Cost is kept proportional to the material, not to
    ``beams x elements``: the mesh is cut into square tiles of ``tile`` x ``tile`` elements, and
    only (tile, beam) pairs where the beam's capsule reaches the tile's circumscribed circle are
    evaluated, at most ``max_pairs`` of them, for at most ``max_beams`` edges per design. The
    densities are exact (to the closed form) whenever neither cap is exceeded; otherwise
    ``edge_overflow`` says how much was left out, so a task can flag the design.

    Attributes:
      mesh: the fixed background mesh (mm).
      region: Shapely polygon of the admissible region, or None for the whole mesh.
      tile: tile size in elements (>= 1).
      subsamples: sub-cells per element and axis (>= 1); the union error at joints and the cap
        error of thin beams fall roughly as ``1 / subsamples**2``, the cost grows as
        ``subsamples**2``.
      max_beams: edges rasterised per design (>= 1), or None for ``6 * n_max``.
      max_pairs: (tile, beam) pairs per design (>= 1), or None for ``6 * n_tiles``.
    """

    mesh: StructuredMesh
    region: object = None
    tile: int = 4
    subsamples: int = 2
    max_beams: int | None = None
    max_pairs: int | None = None

    def __post_init__(self):
        for name in ("tile", "subsamples", "max_beams", "max_pairs"):
            value = getattr(self, name)
            if value is None and name in ("max_beams", "max_pairs"):
                continue
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"Rasteriser: {name} must be an integer >= 1, got {value!r}")
        object.__setattr__(self, "_admissible", admissible_fraction(self.mesh, self.region))
        m, t, s = self.mesh, self.tile, self.subsamples
        nty, ntx = -(-m.nely // t), -(-m.nelx // t)
        # Sub-cell centres of the padded grid, grouped by tile, element-major:
        # [n_tiles, t*t*s*s, 2].
        xc = m.x0 + (np.arange(ntx * t) + 0.5) * m.hx
        yc = m.y0 + (np.arange(nty * t) + 0.5) * m.hy
        gx, gy = np.meshgrid(xc, yc)
        grid = np.stack([gx, gy], -1).reshape(nty, t, ntx, t, 2).transpose(0, 2, 1, 3, 4)
        grid = grid.reshape(nty * ntx, t * t, 1, 2)
        offsets = (np.arange(s) + 0.5) / s - 0.5
        ox, oy = np.meshgrid(offsets * m.hx, offsets * m.hy)
        sub = np.stack([ox.ravel(), oy.ravel()], -1)[None, None]
        object.__setattr__(self, "_points", (grid + sub).reshape(nty * ntx, t * t * s * s, 2))
        object.__setattr__(self, "_tile_grid", (nty, ntx))
        object.__setattr__(self, "_tile_centres", grid[:, :, 0].mean(axis=1))
        object.__setattr__(self, "_tile_radius", 0.5 * np.hypot(t * m.hx, t * m.hy))

    @property
    def n_tiles(self) -> int:
        return self._tile_centres.shape[0]

    @property
    def admissible(self) -> np.ndarray:
        """Area fraction ``[nely, nelx]`` of each element inside the admissible region."""
        return self._admissible

    def beam_slots(self, n_max: int) -> int:
        """Edges rasterised per design of ``n_max`` nodes."""
        all_pairs = n_max * (n_max - 1) // 2
        return min(all_pairs, self.max_beams if self.max_beams is not None else 6 * n_max)

    def pair_slots(self) -> int:
        """(tile, beam) pairs evaluated per design."""
        return self.max_pairs if self.max_pairs is not None else 6 * self.n_tiles


def _sum_of_uniforms_cdf(z, a, b):
    """CDF at ``z`` of U(-a/2, a/2) + U(-b/2, b/2), for widths ``a, b > 0``."""
    s, t = 0.5 * (a + b), 0.5 * jnp.abs(a - b)

    def ramp2(x):
        return jnp.maximum(x, 0.0) ** 2

    return (ramp2(z + s) - ramp2(z + t) - ramp2(z - t) + ramp2(z - s)) / (2.0 * a * b)


def beam_coverage(points, start, end, radius, hx, hy):
    """Covered area fraction of the elements centred at ``points [p, 2]`` by one capsule.

    ``start, end``: ``[2]`` axis end points (mm); ``radius``: half thickness (mm).
    Returns ``[p]`` in [0, 1].
    """
    axis = end - start
    length_sq = jnp.sum(axis**2)
    safe_len_sq = jnp.where(length_sq > 0, length_sq, 1.0)
    rel = points - start
    # Written out: a [p, 2] @ [2] dot_general is slow on CPU under vmap.
    t = jnp.clip((rel[:, 0] * axis[0] + rel[:, 1] * axis[1]) / safe_len_sq, 0.0, 1.0)
    t = jnp.where(length_sq > 0, t, 0.0)
    offset = points - (start + t[:, None] * axis)
    d_sq = jnp.sum(offset**2, axis=1)
    has_d = d_sq > 1e-24
    d = jnp.sqrt(jnp.where(has_d, d_sq, 1.0))
    seg_normal = jnp.where(
        length_sq > 0, jnp.stack([-axis[1], axis[0]]) / jnp.sqrt(safe_len_sq), jnp.array([1.0, 0.0])
    )
    direction = jnp.where(has_d[:, None], offset / d[:, None], seg_normal)
    d = jnp.where(has_d, d, 0.0)
    h = jnp.maximum(hx, hy)
    a = jnp.maximum(jnp.abs(direction[:, 0]) * hx, _MIN_WIDTH * h)
    b = jnp.maximum(jnp.abs(direction[:, 1]) * hy, _MIN_WIDTH * h)
    cover = _sum_of_uniforms_cdf(radius - d, a, b) - _sum_of_uniforms_cdf(-radius - d, a, b)
    return jnp.clip(cover, 0.0, 1.0)


def _segment_distance(points, start, end):
    """Distance ``[p]`` from ``points [p, 2]`` to the segment ``start``-``end``."""
    axis = end - start
    length_sq = jnp.sum(axis**2)
    rel = points - start
    dot = rel[:, 0] * axis[0] + rel[:, 1] * axis[1]
    t = jnp.clip(dot / jnp.where(length_sq > 0, length_sq, 1.0), 0.0, 1.0)
    return jnp.hypot(rel[:, 0] - t * axis[0], rel[:, 1] - t * axis[1])


def _beams(graph: Graph, slots: int):
    """The active edges packed into ``slots`` slots: starts ``[B, 2]``, ends ``[B, 2]``,
    radii ``[B]``, a mask ``[B]`` of the slots in use, and the number of active edges."""
    n = graph.adjacency.shape[0]
    iu, ju = np.triu_indices(n, k=1)
    active = graph.adjacency[iu, ju]
    n_active = jnp.sum(active)
    if slots < iu.size:
        (slot,) = jnp.nonzero(active, size=slots, fill_value=0)
        iu, ju = jnp.asarray(iu)[slot], jnp.asarray(ju)[slot]
        active = jnp.arange(slots) < n_active
    return (graph.positions[iu], graph.positions[ju], 0.5 * graph.thickness[iu, ju], active,
            n_active)


def _work_list(graph: Graph, rasteriser: Rasteriser):
    """The packed beams and the (tile, beam) pairs to evaluate, sorted by tile.

    Returns ``(starts, ends, radii)``, tile ids ``[K]``, beam ids ``[K]``, a mask ``[K]`` of
    the pairs in use, the overflow (edges beyond the beam slots plus pairs beyond ``K``), and
    the counts ``(edges, pairs)`` before truncation.
    """
    slots = rasteriser.beam_slots(graph.adjacency.shape[0])
    starts, ends, radii, active, n_active = _beams(graph, slots)
    centres = jnp.asarray(rasteriser._tile_centres, dtype=starts.dtype)
    dist = jax.vmap(lambda a, b: _segment_distance(centres, a, b), out_axes=1)(starts, ends)
    reach = active[None, :] & (dist - radii[None, :] < rasteriser._tile_radius)  # [tiles, B]
    k = rasteriser.pair_slots()
    (flat,) = jnp.nonzero(reach.ravel(), size=k, fill_value=reach.size - 1)
    n_pairs = jnp.sum(reach)
    in_use = jnp.arange(k) < n_pairs
    overflow = jnp.maximum(n_active - slots, 0) + jnp.maximum(n_pairs - k, 0)
    return (starts, ends, radii), flat // slots, flat % slots, in_use, overflow.astype(jnp.int32), (
        n_active, n_pairs)


def edge_overflow(graph: Graph, rasteriser: Rasteriser) -> jax.Array:
    """Int scalar: edges plus (tile, beam) pairs the rasteriser had to leave out (0: exact)."""
    return _work_list(graph, rasteriser)[4]


def work_needed(graph: Graph, rasteriser: Rasteriser):
    """Int scalars ``(edges, pairs)``: the caps this design needs to be rasterised exactly
    (``max_beams >= edges``; ``max_pairs >= pairs`` once the beams all fit)."""
    return _work_list(graph, rasteriser)[5]


def densities(graph: Graph, rasteriser: Rasteriser) -> jax.Array:
    """Element densities ``[nely, nelx]`` in [0, 1] of one design's topology phenotype.

    Row 0 is the bottom row of the mesh (see ``fem_jax.mesh``). Differentiable with respect to
    node positions and thicknesses (through ``graph.positions`` and ``graph.thickness``).
    """
    return rasterise(graph, rasteriser)[0]


def rasterise(graph: Graph, rasteriser: Rasteriser):
    """``(densities [nely, nelx], overflow)`` of one design from a single work list (see
    ``densities`` and ``edge_overflow``)."""
    mesh, s, t = rasteriser.mesh, rasteriser.subsamples, rasteriser.tile
    (starts, ends, radii), tile_id, beam_id, in_use, overflow, _ = _work_list(graph, rasteriser)
    points = jnp.asarray(rasteriser._points, dtype=starts.dtype)
    hx, hy = mesh.hx / s, mesh.hy / s

    def pair_cover(tile, beam, ok):
        cover = beam_coverage(points[tile], starts[beam], ends[beam], radii[beam], hx, hy)
        return jnp.where(ok, cover, 0.0)

    cover = jax.vmap(pair_cover)(tile_id, beam_id, in_use)  # [K, t*t*s*s]
    cover = jax.ops.segment_max(
        cover, tile_id, num_segments=rasteriser.n_tiles, indices_are_sorted=True
    )
    cover = jnp.maximum(cover, 0.0)  # tiles without pairs come back as -inf
    cover = cover.reshape(-1, t * t, s * s).mean(axis=-1)
    nty, ntx = rasteriser._tile_grid
    grid = cover.reshape(nty, ntx, t, t).transpose(0, 2, 1, 3).reshape(nty * t, ntx * t)
    rho = grid[: mesh.nely, : mesh.nelx]
    return rho * jnp.asarray(rasteriser.admissible, dtype=rho.dtype), overflow


def volume_fraction(rho: jax.Array) -> jax.Array:
    """Material area over the mesh area: ``mean(rho)`` over the last two axes."""
    return jnp.mean(rho, axis=(-2, -1))


def design_densities(nodes: jax.Array, alive: jax.Array, space, rasteriser: Rasteriser):
    """Genes to element densities for one design: ``decode_graph`` then ``densities``.

    ``nodes [n_max, 4]``, ``alive [n_max]``; returns ``[nely, nelx]``. Batch with ``jax.vmap``.
    """
    return densities(decode_graph(nodes, alive, space), rasteriser)


def connected_material(rho: jax.Array, anchors: jax.Array, threshold: float) -> jax.Array:
    """Densities with the material that is not connected to ``anchors`` set to 0.

    ``rho [nely, nelx]``; ``anchors`` bool ``[nely, nelx]`` (elements the supports act on).
    Material is ``rho > threshold`` (the simulator's void test); two material elements are
    connected when they share a mesh node (8-neighbourhood), as they do in the FEM. An island
    that clipping to the admissible region cut off would otherwise be simulated as a free body
    held only by the void springs. Void elements keep their value (the simulator treats them as
    0 already), so a connected design's densities come back unchanged. A flood fill
    (``lax.while_loop`` of 3 x 3 dilations), so jittable and batched with ``vmap``.
    """
    material = rho > threshold
    seed = material & anchors

    def grow(state):
        reached, _ = state
        near = jax.lax.reduce_window(reached, False, jax.lax.bitwise_or, (3, 3), (1, 1), "SAME")
        new = near & material
        return new, jnp.any(new != reached)

    reached, _ = jax.lax.while_loop(lambda s: s[1], grow, (seed, jnp.asarray(True)))
    return jnp.where(material & ~reached, 0.0, rho)
