"""Graph optima against SIMP optima on the three linear structural benchmarks.

For each problem: a single-objective PDNS run (volume fraction as constraint) on the graph
design space, and the SIMP + OC optimum of the same mesh and volume fraction; both evaluated on
the same linear FEM (``fem_jax.linear``, SIMP penalisation p = 3 on the element densities).
Prints objective, ratio and wall times, and writes one figure per problem with the best graph
design's outline drawn over the SIMP density field in grey. With ``--gradient-steps S > 0`` a
second PDNS variant refines every offspring with ``S`` Adam steps (``pdns_jax.refine``) and
gets ``generations / (1 + S)`` generations, so both variants use the same number of FEM solves
(one per evaluation, one per gradient step). With ``--polish-steps S --polish-top K
--polish-rounds R`` a third variant polishes the ``K`` best distinct feasible designs of its
run (``pdns_jax.polish``: ``R`` rounds of ``S`` projected Adam steps each, beams kept within a
round, thinned nodes pruned between rounds) and keeps the best; its PDNS run is shortened by
``ceil(K S R / pop)`` generations, the same budget again.

The same two designs are then evaluated as the finished 0/1 parts they describe, on a mesh
``--refine`` times finer (default 4) with the same linear FEM (``pdns_jax.parts``): the graph
design from its exact geometry (elements more than half covered), the SIMP field interpolated
and thresholded at its own volume fraction. "part ratio" is graph / SIMP there; it is the
comparison ``docs/benchmarks_linear.md`` reports. ``topology_optima.png`` draws the three
problems side by side.

    python benchmarks/topology_optima.py --generations 300 --pop 100 --out docs/img
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fem_jax.linear import volume_fraction  # noqa: E402
from fem_jax.problems import refine  # noqa: E402
from fem_jax.topopt import simp  # noqa: E402
from pdns_jax import config as config_lib  # noqa: E402
from pdns_jax.geometry import topology  # noqa: E402
from pdns_jax.graph import decode_graph  # noqa: E402
from pdns_jax.parts import graph_part, part_objective, simp_part  # noqa: E402
from pdns_jax.polish import polisher  # noqa: E402
from pdns_jax.run import build_engine, evaluator, generation_fn, initial_state  # noqa: E402
from pdns_jax.tasks import make_task  # noqa: E402

ROOT = Path(__file__).parent.parent


def graph_optimum(name, generations, pop, seed, gradient_steps=0, overrides=(),
                  polish=(0, 0, 1)):
    """Best feasible graph design of a PDNS run: (objective, nodes, alive, task, seconds);
    ``overrides``: more ``section.key=value`` settings of the problem's config; ``polish``:
    ``(steps, top, rounds)``, polish the ``top`` best distinct feasible designs and keep the
    best."""
    config = config_lib.load(ROOT / "configs" / f"{name}.toml", [
        f"algorithm.pop_size={pop}", f"algorithm.n_offspring={pop}", f"run.seed={seed}",
        f"budget.generations={generations}", f"algorithm.gradient_steps={gradient_steps}",
        *overrides])
    task = make_task(config)
    engine = build_engine(config, task)
    evaluate = evaluator(task)
    t0 = time.perf_counter()
    state = initial_state(config, task, engine, evaluate)
    step = generation_fn(engine, evaluate)
    for _ in range(generations):
        state = step(state)
    f = np.asarray(state.objectives[:, 0])
    ok = np.asarray(state.constraints) <= 0
    seconds = time.perf_counter() - t0
    if not ok.any():
        return np.inf, None, None, task, seconds
    g = state.genotypes.population
    order = np.nonzero(ok)[0][np.argsort(f[ok], kind="stable")]
    _, first = np.unique(f[order], return_index=True)  # copies of one design polish alike
    top = order[np.sort(first)][: max(1, polish[1])]
    nodes, alive, f_top = np.asarray(g.nodes[top]), np.asarray(g.alive[top]), f[top]
    if polish[0]:
        nodes, alive, f_top, sound, _ = jax.tree_util.tree_map(np.asarray, jax.jit(
            polisher(task, polish[0], rounds=polish[2]))(nodes, alive))
        f_top = np.where(sound, f_top, np.inf)
        seconds = time.perf_counter() - t0
    best = int(np.argmin(f_top))
    return f_top[best], nodes[best], alive[best], task, seconds


def figure(task, nodes, alive, simp_rho, title, path):
    mesh = task.problem.mesh
    fig, ax = plt.subplots(figsize=(6, 6 * mesh.height / mesh.width + 0.6))
    draw(ax, task, nodes, alive, simp_rho, title)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def panels(rows, path):
    """The problems side by side: each graph design over its SIMP optimum (``rows``: tuples of
    ``draw``'s arguments after ``ax``)."""
    fig, axes = plt.subplots(1, len(rows), figsize=(4.5 * len(rows), 2.8), squeeze=False)
    for ax, row in zip(axes[0], rows, strict=True):
        draw(ax, *row)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def draw(ax, task, nodes, alive, simp_rho, title):
    """The graph design's outline (blue) over the SIMP density field (grey)."""
    mesh = task.problem.mesh
    ax.imshow(simp_rho, origin="lower", cmap="Greys", vmin=0, vmax=1, alpha=0.5,
              extent=(mesh.x0, mesh.x0 + mesh.width, mesh.y0, mesh.y0 + mesh.height))
    if nodes is not None:
        graph = decode_graph(nodes, alive, task.space)
        shape = topology(type(graph)(*(np.asarray(x) for x in graph)))
        for poly in getattr(shape, "geoms", [shape]):
            xy = np.asarray(poly.exterior.coords)
            ax.plot(xy[:, 0], xy[:, 1], color="C0", lw=1.2)
            for hole in poly.interiors:
                xy = np.asarray(hole.coords)
                ax.plot(xy[:, 0], xy[:, 1], color="C0", lw=0.8)
    ax.set_xlim(mesh.x0, mesh.x0 + mesh.width)
    ax.set_ylim(mesh.y0, mesh.y0 + mesh.height)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)


def parts(task, nodes, alive, simp_rho, factor):
    """Objectives and volume fractions (passive elements imposed) of both designs as 0/1 parts
    on the refined problem: ``(simp, graph, simp volume, graph volume)``."""
    fine = refine(task.problem, factor)
    s_part = simp_part(simp_rho, task.problem.mesh, fine.mesh, fine.passive_solid,
                       fine.passive_void)
    s_vol = float(volume_fraction(fine, s_part.astype(float)))
    if nodes is None:
        return part_objective(fine, s_part), np.inf, s_vol, np.nan
    g_part = graph_part(decode_graph(nodes, alive, task.space), fine.mesh)
    return (part_objective(fine, s_part), part_objective(fine, g_part), s_vol,
            float(volume_fraction(fine, g_part.astype(float))))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", default=["mbb", "inverter", "gripper"])
    parser.add_argument("--generations", type=int, default=100)
    parser.add_argument("--pop", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--simp-iter", type=int, default=200)
    parser.add_argument("--gradient-steps", type=int, default=0,
                        help="also run gradient-assisted PDNS with this many Adam steps")
    parser.add_argument("--polish-steps", type=int, default=125,
                        help="also run PDNS + polish, this many steps per round (0: off)")
    parser.add_argument("--polish-top", type=int, default=16,
                        help="designs polished at the end of the polish variant's run")
    parser.add_argument("--polish-rounds", type=int, default=2,
                        help="polish rounds, thinned nodes pruned between them")
    parser.add_argument("--skip-plain", action="store_true",
                        help="run only the gradient and polish variants")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for the graph runs, e.g. genotype.th_max=6")
    parser.add_argument("--refine", type=int, default=4,
                        help="mesh refinement of the 0/1 part evaluation")
    parser.add_argument("--out", default="docs/img")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, load {os.getloadavg()[0]:.1f}; "
          f"PDNS pop {args.pop} x {args.generations} generations; overrides {args.set}")
    print(f"{'problem':>9} {'mesh':>6} {'V*':>4} {'variant':>9} {'FEM solves':>10} "
          f"{'SIMP':>11} {'graph':>11} {'ratio':>6} {'SIMP s':>7} {'graph s':>8} | parts x"
          f"{args.refine}: {'SIMP':>11} {'graph':>11} {'ratio':>6} {'vol S':>5} {'vol G':>5}")
    rows = []
    for name in args.problems:
        variants = [] if args.skip_plain else [("plain", 0, args.generations, (0, 0, 1))]
        if args.gradient_steps:
            s = args.gradient_steps
            variants.append((f"grad x{s}", s, max(1, args.generations // (1 + s)), (0, 0, 1)))
        if args.polish_steps:
            polish = (args.polish_steps, args.polish_top, args.polish_rounds)
            gens = args.generations - -(-int(np.prod(polish)) // args.pop)
            if gens < 1:
                parser.error("the polish (steps x top x rounds) exceeds the run's FEM solves")
            variants.append(("polish", 0, gens, polish))
        res = None
        for label, steps, gens, polish in variants:
            f_graph, nodes, alive, task, t_graph = graph_optimum(name, gens, args.pop, args.seed,
                                                                steps, args.set, polish)
            if res is None:
                res = simp(task.problem, n_iter=args.simp_iter)
            ratio = f_graph / res.objective
            mesh = task.problem.mesh
            solves = args.pop * (1 + gens * (1 + steps)) + int(np.prod(polish))
            p_simp, p_graph, v_simp, v_graph = parts(task, nodes, alive, res.rho, args.refine)
            print(f"{name:>9} {f'{mesh.nelx}x{mesh.nely}':>6} {task.problem.volfrac:4.2f} "
                  f"{label:>9} {solves:10d} {res.objective:11.5g} {f_graph:11.5g} {ratio:6.3f} "
                  f"{res.seconds:7.1f} {t_graph:8.1f} | {'':>9}{p_simp:11.5g} {p_graph:11.5g} "
                  f"{p_graph / p_simp:6.3f} {v_simp:5.3f} {v_graph:5.3f}", flush=True)
            suffix = {"plain": "", "polish": "_polish"}.get(label, "_gradient")
            title = (f"{name} ({label}): graph / SIMP {ratio:.2f}, as parts "
                     f"{p_graph / p_simp:.2f}")
            figure(task, nodes, alive, res.rho, title, out / f"topology_{name}{suffix}.png")
            if label == ("polish" if args.polish_steps else "plain"):
                rows.append((task, nodes, alive, res.rho, title))
    if rows:
        panels(rows, out / "topology_optima.png")


if __name__ == "__main__":
    main()
