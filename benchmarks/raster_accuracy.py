"""Accuracy of the rasterised volume fraction against the exact Shapely area.

Random designs of the grasping domain (SPEC; 50 x 26 mm minus the large object plus clearance),
``--designs`` per setting, on a 100x40 mesh; for each maximum beam thickness and sub-sampling
level: mean and max relative error of ``mean(rho)`` against ``area(union of beams ∩ region)``.

    python benchmarks/raster_accuracy.py
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from fem_jax.mesh import StructuredMesh
from pdns_jax.design.genotype import DesignSpace, random_population
from pdns_jax.design.geometry import rectangle_minus_discs, topology
from pdns_jax.design.graph import decode_graph
from pdns_jax.design.phenotype import Rasteriser, design_densities, volume_fraction

BOUNDS = (0.0, 50.0, -18.0, 8.0)


def errors(th_max, subsamples, n_designs, n_alive, mesh, region):
    space = DesignSpace.with_fixed_points(
        32, BOUNDS, [(0.0, 8.0), (0.0, -6.0)], d_max=0.3, th_max=th_max
    )
    rast = Rasteriser(mesh, region, subsamples=subsamples)
    pop = random_population(jax.random.key(7), space, n_designs, n_alive)
    vf = np.asarray(volume_fraction(jax.jit(jax.vmap(
        lambda n, a: design_densities(n, a, space, rast)))(pop.nodes, pop.alive)))
    graphs = jax.vmap(lambda n, a: decode_graph(n, a, space))(pop.nodes, pop.alive)
    rel = []
    for p in range(n_designs):
        graph = jax.tree.map(lambda x, p=p: np.asarray(x[p]), graphs)
        if graph.adjacency.any():
            exact = topology(graph, region).area / (mesh.width * mesh.height)
            rel.append((vf[p] - exact) / exact)
    return np.array(rel)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=80)
    parser.add_argument("--alive", type=int, default=20)
    args = parser.parse_args(argv)
    mesh = StructuredMesh(100, 40, 50.0, 26.0, 0.0, -18.0)
    region = rectangle_minus_discs(BOUNDS, [(28.0, -18.0, 17.5)], clearance=0.5)
    print(f"mesh 100x40 (element {mesh.hx:.2f} x {mesh.hy:.2f} mm), {args.alive} alive free nodes")
    print(f"{'th_max mm':>9} {'subsamples':>10} {'designs':>7} {'mean err %':>10} "
          f"{'max |err| %':>11}")
    for th_max in (1.5, 3.0, 4.5):
        for s in (1, 2, 3):
            rel = errors(th_max, s, args.designs, args.alive, mesh, region)
            print(f"{th_max:9.1f} {s:10d} {rel.size:7d} {100 * rel.mean():+10.2f} "
                  f"{100 * np.abs(rel).max():11.2f}", flush=True)


if __name__ == "__main__":
    main()
