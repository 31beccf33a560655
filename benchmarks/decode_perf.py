"""Decoding + rasterisation throughput: genes -> graph -> element densities, jitted and batched.

Times a population of ``--pop`` random designs on the grasping domain of SPEC (50 x 26 mm minus
the large object), for ``n_max`` in {16, 32, 64} and meshes 50x20, 100x40, 200x80; compile time
and run time (best of ``--repeat``) are reported separately, with the designs the rasteriser had
to truncate (``edge_overflow > 0``). Random designs have 3/4 of the nodes alive. With ``--fit``
the work-list caps are sized from the population itself (1.2 x its largest need), so that no
design is truncated; otherwise the ``Rasteriser`` defaults are used.

    python benchmarks/decode_perf.py              # full table
    python benchmarks/decode_perf.py --quick      # the headline case only (300 x 32 x 100x40)
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

from fem_jax.mesh import StructuredMesh
from pdns_jax.design.genotype import DesignSpace, random_population
from pdns_jax.design.geometry import rectangle_minus_discs
from pdns_jax.design.graph import decode_graph
from pdns_jax.design.phenotype import Rasteriser, densities, edge_overflow, work_needed

BOUNDS = (0.0, 50.0, -18.0, 8.0)


def needed_caps(pop, space, rast):
    """Caps (edges, pairs) that rasterise every design of ``pop`` exactly, with 20% margin."""
    wide = Rasteriser(rast.mesh, rast.region, subsamples=rast.subsamples,
                      max_beams=space.n_max * (space.n_max - 1) // 2, max_pairs=1)
    need = jax.jit(jax.vmap(lambda n, a: work_needed(decode_graph(n, a, space), wide)))
    edges, pairs = need(pop.nodes, pop.alive)
    return max(1, int(1.2 * int(edges.max()))), max(1, int(1.2 * int(pairs.max())))


def measure(n_max, nelx, nely, pop_size, repeat, th_max, subsamples, fit):
    region = rectangle_minus_discs(BOUNDS, [(28.0, -18.0, 17.5)], clearance=0.5)
    space = DesignSpace.with_fixed_points(
        n_max, BOUNDS, [(0.0, 8.0), (0.0, -6.0)], d_max=0.3, th_max=th_max
    )
    rast = Rasteriser(StructuredMesh(nelx, nely, 50.0, 26.0, 0.0, -18.0), region,
                      subsamples=subsamples)
    pop = random_population(jax.random.key(0), space, pop_size, (3 * n_max) // 4)
    if fit:
        beams, pairs = needed_caps(pop, space, rast)
        rast = Rasteriser(rast.mesh, region, subsamples=subsamples, max_beams=beams,
                          max_pairs=pairs)

    def one(nodes, alive):
        graph = decode_graph(nodes, alive, space)
        return densities(graph, rast), edge_overflow(graph, rast)

    fn = jax.jit(jax.vmap(one))
    t0 = time.perf_counter()
    compiled = fn.lower(pop.nodes, pop.alive).compile()
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        rho, overflow = jax.block_until_ready(compiled(pop.nodes, pop.alive))
        runs.append(time.perf_counter() - t0)
    caps = (rast.beam_slots(n_max), rast.pair_slots())
    return compile_s, min(runs), int(np.sum(np.asarray(overflow) > 0)), caps


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pop", type=int, default=300)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--th-max", type=float, default=3.0, help="maximum beam thickness (mm)")
    parser.add_argument("--subsamples", type=int, default=2)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--fit", action="store_true", help="size the caps from the population")
    args = parser.parse_args(argv)
    cases = [(32, 100, 40)]
    if not args.quick:
        cases += [(16, 100, 40), (64, 100, 40), (32, 50, 20), (32, 200, 80)]
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, {os.cpu_count()} cpus, "
          f"load {os.getloadavg()[0]:.1f}, pop {args.pop}, subsamples {args.subsamples}, "
          f"caps {'fitted' if args.fit else 'default'}")
    print(f"{'n_max':>5} {'mesh':>7} {'compile s':>9} {'run s':>7} {'ms/design':>9} "
          f"{'truncated':>9} {'beams':>6} {'pairs':>6}")
    for n_max, nelx, nely in cases:
        c, r, bad, (beams, pairs) = measure(n_max, nelx, nely, args.pop, args.repeat,
                                            args.th_max, args.subsamples, args.fit)
        print(f"{n_max:5d} {f'{nelx}x{nely}':>7} {c:9.2f} {r:7.3f} {1e3 * r / args.pop:9.2f} "
              f"{bad:9d} {beams:6d} {pairs:6d}", flush=True)


if __name__ == "__main__":
    main()
