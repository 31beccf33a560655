"""Finished parts: a graph design and a SIMP density field as the 0/1 parts they describe.

The evaluation protocol of ``benchmarks/topology_optima.py`` (``docs/benchmarks_linear.md``):
both sides are judged as solid-or-void parts on the same finer mesh
(:func:`fem_jax.problems.refine`) with the same linear FEM, so neither the graph's anti-aliased
edge elements (penalised as rho^3 on the optimisation mesh) nor SIMP's filtered grey field
decides the comparison.

* :func:`graph_part`: an element of the fine mesh is solid when the design's exact geometry
  (the union of its beams, Shapely) covers more than half of it.
* :func:`simp_part`: the SIMP field interpolated bilinearly to the fine element centres and
  thresholded at the level that keeps its volume fraction, passive elements as they are.

Host-side (NumPy/Shapely).
"""

from __future__ import annotations

import numpy as np
import shapely

from fem_jax import linear
from fem_jax.mesh import StructuredMesh
from fem_jax.problems import Problem
from pdns_jax.design.geometry import topology
from pdns_jax.design.graph import Graph
from pdns_jax.design.phenotype import admissible_fraction

__all__ = ["graph_part", "simp_part", "interpolate", "part_objective"]


def graph_part(graph: Graph, mesh: StructuredMesh) -> np.ndarray:
    """bool ``[nely, nelx]``: elements of ``mesh`` more than half covered by the graph's
    beams (all void when the graph has no beam or none of it lies on the mesh)."""
    shape = topology(type(graph)(*(np.asarray(x) for x in graph)))
    box = shapely.box(mesh.x0, mesh.y0, mesh.x0 + mesh.width, mesh.y0 + mesh.height)
    if shape.is_empty or shape.intersection(box).area <= 0:
        return np.zeros(mesh.shape, bool)
    return admissible_fraction(mesh, shape) > 0.5


def simp_part(rho: np.ndarray, coarse: StructuredMesh, fine: StructuredMesh,
              passive_solid=None, passive_void=None) -> np.ndarray:
    """bool ``[nely, nelx]`` of ``fine``: the field ``rho [coarse.nely, coarse.nelx]`` (in
    [0, 1]) interpolated to ``fine`` (:func:`interpolate`) and thresholded so that the part's
    volume fraction is ``mean(rho)`` (to one fine element; the densest elements are solid).
    ``passive_solid`` / ``passive_void`` (bool, ``fine``'s shape) are solid / void whatever the
    field; the threshold picks among the other elements."""
    field = interpolate(rho, coarse, fine)
    if passive_solid is not None:
        field = np.where(passive_solid, np.inf, field)
    if passive_void is not None:
        field = np.where(passive_void, -np.inf, field)
    n_solid = int(round(np.mean(rho) * field.size))
    part = np.zeros(field.size, bool)
    part[np.argsort(-field, axis=None, kind="stable")[:n_solid]] = True
    return part.reshape(fine.shape)


def interpolate(rho: np.ndarray, coarse: StructuredMesh, fine: StructuredMesh) -> np.ndarray:
    """``rho [coarse.nely, coarse.nelx]`` interpolated bilinearly between coarse element
    centres (constant beyond the outer ones) at the element centres of ``fine`` (same
    domain): ``[fine.nely, fine.nelx]``."""
    rho = np.asarray(rho, float)
    if rho.shape != coarse.shape:
        raise ValueError(f"simp_part: rho must be {coarse.shape}, got {rho.shape}")
    if (fine.x0, fine.y0, fine.width, fine.height) != (coarse.x0, coarse.y0, coarse.width,
                                                       coarse.height):
        raise ValueError("simp_part: the two meshes must cover the same domain")
    c = fine.centroids
    gx = np.clip((c[..., 0] - coarse.x0) / coarse.hx - 0.5, 0.0, coarse.nelx - 1)
    gy = np.clip((c[..., 1] - coarse.y0) / coarse.hy - 0.5, 0.0, coarse.nely - 1)
    ix = np.minimum(np.floor(gx).astype(int), max(coarse.nelx - 2, 0))
    iy = np.minimum(np.floor(gy).astype(int), max(coarse.nely - 2, 0))
    tx, ty = gx - ix, gy - iy
    jx, jy = np.minimum(ix + 1, coarse.nelx - 1), np.minimum(iy + 1, coarse.nely - 1)
    return ((1 - ty) * ((1 - tx) * rho[iy, ix] + tx * rho[iy, jx])
            + ty * ((1 - tx) * rho[jy, ix] + tx * rho[jy, jx]))


def part_objective(problem: Problem, part: np.ndarray) -> float:
    """Objective of a 0/1 part on ``problem`` (same linear FEM and ``E_min`` as the
    optimisation: :func:`fem_jax.linear.objective`; passives imposed)."""
    return float(linear.objective(problem, np.asarray(part, float)))
