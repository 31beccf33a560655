"""Behavioural descriptors: a registry of bounded features of a decoded design, each in [0, 1].

A feature is a function of a :class:`DescriptorInput` (one design; batch with ``jax.vmap``)
returning a float scalar in [0, 1], finite for every design, empty ones included. Graph
features are computed on the kept graph (the components holding a boundary-condition node);
"kept nodes" below are its nodes, ``n`` their number, ``m`` its number of edges. Formulas and
the default choice are documented in ``docs/descriptors.md``.

Register a new feature with ``@register("name", needs_density=...)``; choose a descriptor with
``descriptor(input, names)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pdns_jax.design.graph import Graph


class DescriptorInput(NamedTuple):
    """What the features of one design may read.

    Attributes:
      nodes: float ``[n_max, 4]`` genes ``[x, y, w_d, w_th]`` in [0, 1].
      graph: the decoded ``Graph`` (pruned adjacency, kept nodes).
      rho: element densities ``[nely, nelx]`` (None if no feature in use needs them).
    """

    nodes: jax.Array
    graph: Graph
    rho: jax.Array | None = None


class Feature(NamedTuple):
    fn: Callable[[DescriptorInput], jax.Array]
    needs_density: bool
    group: str


REGISTRY: dict[str, Feature] = {}

DEFAULT_DESCRIPTOR = (
    "centroid_x",
    "centroid_y",
    "spread",
    "mean_thickness",
    "edge_density",
    "assortativity",
    "clustering",
    "degree_entropy",
    "algebraic_connectivity",
    "volume_fraction",
)


def register(name: str, *, group: str, needs_density: bool = False):
    """Decorator adding a feature ``fn(DescriptorInput) -> scalar in [0, 1]`` to the registry."""

    def add(fn):
        if name in REGISTRY:
            raise ValueError(f"descriptor feature {name!r} is already registered")
        REGISTRY[name] = Feature(fn, needs_density, group)
        return fn

    return add


def check_names(names) -> tuple[str, ...]:
    """Validate feature names; returns them as a tuple. Raises ``ValueError`` naming the unknown."""
    names = tuple(names)
    if not names:
        raise ValueError("a descriptor needs at least one feature")
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise ValueError(f"unknown descriptor feature(s) {unknown}; known: {sorted(REGISTRY)}")
    return names


def needs_density(names) -> bool:
    return any(REGISTRY[n].needs_density for n in check_names(names))


def descriptor(inp: DescriptorInput, names=DEFAULT_DESCRIPTOR) -> jax.Array:
    """Float ``[len(names)]`` descriptor of one design, each entry in [0, 1]."""
    names = check_names(names)
    if inp.rho is None and needs_density(names):
        raise ValueError(f"features {[n for n in names if REGISTRY[n].needs_density]} need rho")
    values = [REGISTRY[n].fn(inp) for n in names]
    return jnp.clip(jnp.stack([jnp.asarray(v, dtype=inp.nodes.dtype) for v in values]), 0.0, 1.0)


# ---- helpers -------------------------------------------------------------------------------


def _kept_mean(values, kept):
    n = jnp.sum(kept)
    return jnp.where(n > 0, jnp.sum(jnp.where(kept, values, 0.0)) / jnp.maximum(n, 1), 0.0)


def _degrees(graph: Graph):
    return jnp.sum(graph.adjacency, axis=1).astype(jnp.float64)


# ---- node-spatial --------------------------------------------------------------------------


@register("centroid_x", group="node-spatial")
def centroid_x(inp):
    """Mean gene x of the kept nodes (0 = left edge of the domain, 1 = right)."""
    return _kept_mean(inp.nodes[:, 0], inp.graph.kept)


@register("centroid_y", group="node-spatial")
def centroid_y(inp):
    """Mean gene y of the kept nodes (0 = bottom, 1 = top)."""
    return _kept_mean(inp.nodes[:, 1], inp.graph.kept)


@register("spread", group="node-spatial")
def spread(inp):
    """RMS gene-space distance of the kept nodes to their centroid over its maximum sqrt(1/2)."""
    kept = inp.graph.kept
    xy = inp.nodes[:, :2]
    centre = jnp.stack([_kept_mean(xy[:, 0], kept), _kept_mean(xy[:, 1], kept)])
    sq = jnp.sum((xy - centre) ** 2, axis=1)
    return jnp.sqrt(_kept_mean(sq, kept) / 0.5 + 1e-300)


# ---- node-attribute ------------------------------------------------------------------------


@register("mean_thickness", group="node-attribute")
def mean_thickness(inp):
    """Mean thickness gene ``w_th`` of the kept nodes."""
    return _kept_mean(inp.nodes[:, 3], inp.graph.kept)


@register("std_thickness", group="node-attribute")
def std_thickness(inp):
    """Standard deviation of ``w_th`` over the kept nodes, over its maximum 1/2."""
    w = inp.nodes[:, 3]
    mean = _kept_mean(w, inp.graph.kept)
    return 2.0 * jnp.sqrt(_kept_mean((w - mean) ** 2, inp.graph.kept) + 1e-300)


@register("mean_distance_weight", group="node-attribute")
def mean_distance_weight(inp):
    """Mean distance-weight gene ``w_d`` of the kept nodes."""
    return _kept_mean(inp.nodes[:, 2], inp.graph.kept)


# ---- graph ---------------------------------------------------------------------------------


@register("relative_size", group="graph")
def relative_size(inp):
    """Kept nodes over ``n_max``."""
    return jnp.sum(inp.graph.kept) / inp.graph.kept.shape[0]


@register("edge_density", group="graph")
def edge_density(inp):
    """``m / (n (n - 1) / 2)``; 0 when ``n < 2``."""
    n = jnp.sum(inp.graph.kept).astype(jnp.float64)
    m = jnp.sum(inp.graph.adjacency) / 2.0
    return jnp.where(n > 1, m / jnp.maximum(n * (n - 1) / 2.0, 1.0), 0.0)


@register("assortativity", group="graph")
def assortativity(inp):
    """Degree assortativity ``r`` (Newman 2002; networkx's definition) mapped to ``(r + 1) / 2``.

    ``r`` is the Pearson correlation of the degrees at the two ends of an edge (both
    orientations counted); 0 (so 0.5) when it is undefined (no edges, or all ends of equal degree).
    """
    adj = inp.graph.adjacency.astype(jnp.float64)
    deg = jnp.sum(adj, axis=1)
    pairs = jnp.sum(adj)  # ordered pairs = 2 m
    safe = jnp.maximum(pairs, 1.0)
    mean = jnp.sum(adj * deg[:, None]) / safe
    second = jnp.sum(adj * deg[:, None] ** 2) / safe
    cross = jnp.sum(adj * deg[:, None] * deg[None, :]) / safe
    var = second - mean**2
    defined = (pairs > 0) & (var > 1e-12 * jnp.maximum(second, 1.0))
    r = jnp.where(defined, (cross - mean**2) / jnp.where(defined, var, 1.0), 0.0)
    return (jnp.clip(r, -1.0, 1.0) + 1.0) / 2.0


@register("clustering", group="graph")
def clustering(inp):
    """Average local clustering coefficient over the kept nodes (nodes of degree < 2 count 0)."""
    adj = inp.graph.adjacency.astype(jnp.float64)
    deg = jnp.sum(adj, axis=1)
    triangles = jnp.sum((adj @ adj) * adj, axis=1) / 2.0
    pairs = deg * (deg - 1) / 2.0
    local = jnp.where(deg > 1, triangles / jnp.maximum(pairs, 1.0), 0.0)
    return _kept_mean(local, inp.graph.kept)


@register("degree_entropy", group="graph")
def degree_entropy(inp):
    """Shannon entropy of the kept nodes' degree distribution over ``log(n_max)``."""
    kept = inp.graph.kept
    n_max = kept.shape[0]
    deg = jnp.sum(inp.graph.adjacency, axis=1)
    counts = jnp.sum(jax.nn.one_hot(deg, n_max) * kept[:, None], axis=0)
    p = counts / jnp.maximum(jnp.sum(counts), 1.0)
    h = -jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0))
    return h / jnp.log(n_max)


@register("algebraic_connectivity", group="graph")
def algebraic_connectivity(inp):
    """Second-smallest Laplacian eigenvalue of the kept graph over ``n`` (``lambda_2 <= n``).

    0 when the kept graph is disconnected or ``n < 2``; 1 for a complete graph.
    """
    adj = inp.graph.adjacency.astype(jnp.float64)
    kept = inp.graph.kept
    n_max = kept.shape[0]
    n = jnp.sum(kept)
    lap = jnp.diag(jnp.sum(adj, axis=1)) - adj
    # Nodes outside the kept graph get an isolated eigenvalue above every kept one (<= n_max).
    lap = lap + jnp.diag(jnp.where(kept, 0.0, 2.0 * n_max + 1.0))
    eig = jnp.linalg.eigvalsh(lap)
    return jnp.where(n > 1, jnp.maximum(eig[1], 0.0) / jnp.maximum(n, 1), 0.0)


# ---- geometry (from the element densities) ------------------------------------------------


@register("volume_fraction", group="geometry", needs_density=True)
def volume_fraction(inp):
    """Mean element density over the background mesh."""
    return jnp.mean(inp.rho)


@register("compactness", group="geometry", needs_density=True)
def compactness(inp):
    """Isoperimetric ratio ``4 pi A / P**2`` of the material (1 for a disc, ~0 for thin beams).

    ``A = sum(rho)`` and ``P`` the isotropic total variation of ``rho`` (gradients at element
    corners), both in element units (the element grid read as unit squares).
    """
    rho = jnp.pad(inp.rho, 1)
    dx = jnp.diff(rho, axis=1)  # [nely + 2, nelx + 1]
    dy = jnp.diff(rho, axis=0)  # [nely + 1, nelx + 2]
    gx = 0.5 * (dx[1:, :] + dx[:-1, :])  # at the corners: [nely + 1, nelx + 1]
    gy = 0.5 * (dy[:, 1:] + dy[:, :-1])
    perimeter = jnp.sum(jnp.sqrt(gx**2 + gy**2 + 1e-300))
    area = jnp.sum(inp.rho)
    return jnp.where(perimeter > 0, 4 * jnp.pi * area / jnp.maximum(perimeter, 1e-12) ** 2, 0.0)


def _density_centroid(rho, axis):
    n = rho.shape[axis]
    coord = (jnp.arange(n) + 0.5) / n
    weights = jnp.sum(rho, axis=1 - axis)
    mass = jnp.sum(weights)
    return jnp.where(mass > 0, jnp.sum(weights * coord) / jnp.maximum(mass, 1e-300), 0.5)


@register("geometric_centroid_x", group="geometry", needs_density=True)
def geometric_centroid_x(inp):
    """Material centroid's x over the mesh width (0.5 for an empty design)."""
    return _density_centroid(inp.rho, 1)


@register("geometric_centroid_y", group="geometry", needs_density=True)
def geometric_centroid_y(inp):
    """Material centroid's y over the mesh height (0.5 for an empty design)."""
    return _density_centroid(inp.rho, 0)
