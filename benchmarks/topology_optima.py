"""Graph optima against SIMP optima on the three linear structural benchmarks.

For each problem: single-objective PDNS runs (volume fraction as constraint) on the graph
design space, and the SIMP + OC optimum of the same mesh and volume fraction; both evaluated on
the same linear FEM (``fem_jax.linear``): SIMP's densities penalised with p = 3, the graph
design's partly covered elements with ``task.cover_penal``. ``--variants`` picks the runs, each
making the FEM solves of a plain run of ``--generations`` (one per evaluation, one per gradient
or polish step):

* ``plain``: PDNS alone.
* ``gradient``: every offspring refined with ``--gradient-steps S`` Adam steps
  (``pdns_jax.search.refine``), ``generations / (1 + S)`` generations.
* ``polish``: PDNS, then the ``--polish-top K`` best distinct feasible designs polished
  (``pdns_jax.search.polish``: ``--polish-rounds R`` rounds of ``--polish-steps S`` projected Adam
  steps, beams kept within a round, thinned nodes pruned between rounds) and the best kept;
  the run is ``ceil(K S R / pop)`` generations shorter.
* ``memetic``: the same, and every ``--memetic-every`` generations the ``--memetic-top`` best
  designs are polished for ``--memetic-steps`` steps and rejoin the search as offspring.
* ``truss`` (MBB only, not a search): SIMP's layout drawn by hand as one graph design (chains
  of nodes along its six members) and polished like the others; it tells what the
  representation can express from what the search finds.

The same designs are then evaluated as the finished 0/1 parts they describe, on a mesh
``--refine`` times finer (default 4) with the same linear FEM (``pdns_jax.design.parts``): the graph
design from its exact geometry (elements more than half covered), the SIMP field interpolated
and thresholded at its own volume fraction. "part ratio" is graph / SIMP there; it is the
comparison ``docs/benchmarks_linear.md`` reports. ``topology_optima.png`` draws the three
problems side by side (the memetic variant's designs, else the polish variant's).

    python benchmarks/topology_optima.py --generations 300 --pop 100 --out docs/img
"""

from __future__ import annotations

import argparse
import dataclasses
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
from pdns_jax.design.genotype import Population  # noqa: E402
from pdns_jax.design.geometry import topology  # noqa: E402
from pdns_jax.design.graph import decode_graph  # noqa: E402
from pdns_jax.design.parts import graph_part, part_objective, simp_part  # noqa: E402
from pdns_jax.run import (  # noqa: E402
    build_engine,
    evaluator,
    generation_fn,
    initial_state,
    tell_fn,
)
from pdns_jax.runtime import config as config_lib  # noqa: E402
from pdns_jax.search.polish import polisher  # noqa: E402
from pdns_jax.tasks import make_task  # noqa: E402
from pdns_jax.tasks.grasp import chain_design  # noqa: E402

ROOT = Path(__file__).parent.parent


def _top_distinct(state, k):
    """Indices of the ``k`` best distinct feasible designs of ``state`` (copies of one design
    polish alike), best first."""
    f = np.asarray(state.objectives[:, 0])
    ok = np.asarray(state.constraints) <= 0
    order = np.nonzero(ok)[0][np.argsort(f[ok], kind="stable")]
    _, first = np.unique(f[order], return_index=True)
    return order[np.sort(first)][:k]


def graph_optimum(name, generations, pop, seed, gradient_steps=0, overrides=(),
                  polish=(0, 0, 1), memetic=(0, 0, 0), polish_penal=None):
    """Best feasible graph design of a PDNS run: (objective, nodes, alive, task, seconds);
    ``overrides``: more ``section.key=value`` settings of the problem's config; ``polish``:
    ``(steps, top, rounds)``, polish the ``top`` best distinct feasible designs and keep the
    best; ``memetic``: ``(every, top, steps)``, after every ``every``-th generation but the
    last, the ``top`` best distinct feasible designs are polished (one round of ``steps``) and
    join the competition as offspring (``top * (steps + 1)`` FEM solves each time);
    ``polish_penal``: the final polish (and the objective returned) under this stiffness
    exponent of partial cover instead of the search's ``task.cover_penal``."""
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
    every, k_memetic, s_memetic = memetic
    if every:
        improve = jax.jit(polisher(task, s_memetic))
        tell, evaluate_few = tell_fn(engine), jax.jit(task.evaluate)
    for gen in range(1, generations + 1):
        state = step(state)
        if every and gen % every == 0 and gen < generations:
            pick = _top_distinct(state, k_memetic)
            if pick.size == 0:
                continue
            g = state.genotypes.population
            nodes, alive, *_ = improve(g.nodes[pick], g.alive[pick])
            polished = Population(nodes, alive)
            state = tell(state, polished, evaluate_few(polished))
    seconds = time.perf_counter() - t0
    top = _top_distinct(state, max(1, polish[1]))
    if top.size == 0:
        return np.inf, None, None, task, seconds
    g = state.genotypes.population
    f_top = np.asarray(state.objectives[top, 0])
    nodes, alive = np.asarray(g.nodes[top]), np.asarray(g.alive[top])
    if polish[0]:
        final = task if polish_penal is None else dataclasses.replace(
            task, problem=with_penal(task.problem, polish_penal))
        nodes, alive, f_top, sound, _ = jax.tree_util.tree_map(np.asarray, jax.jit(
            polisher(final, polish[0], rounds=polish[2]))(nodes, alive))
        f_top = np.where(sound, f_top, np.inf)
        seconds = time.perf_counter() - t0
    best = int(np.argmin(f_top))
    return f_top[best], nodes[best], alive[best], task, seconds


def memetic_generations(generations, pop, polish, memetic):
    """The most generations a memetic run may have within the FEM solves of a plain run of
    ``generations``: ``pop (1 + g) + floor((g - 1) / every) top (steps + 1) + polish``."""
    every, top, steps = memetic
    budget = pop * (1 + generations) - int(np.prod(polish))
    g = generations
    while g > 0 and pop * (1 + g) + (g - 1) // every * top * (steps + 1) > budget:
        g -= 1
    return g


def with_penal(problem, penal):
    """``problem`` with stiffness exponent ``penal`` (SIMP's is 3; the graph runs may use
    another, ``task.cover_penal``)."""
    return dataclasses.replace(problem, material=dataclasses.replace(problem.material,
                                                                     penal=penal))


# SIMP's MBB optimum (60x20, V* 0.3, read off its density field) as polylines in elements:
# top chord, the diagonal from the load, the bottom chord to the symmetry line, the rising
# diagonal, the diagonal to the roller and the bottom chord to it.
TRUSS_MEMBERS = (((0, 20), (2.5, 19.5), (43, 19)), ((0, 20), (2, 18), (21, 2)),
                 ((21, 2), (0.5, 2)), ((21, 2), (42, 18.5)), ((43, 19), (58.5, 1.5)),
                 ((21, 2), (58.5, 1.5)))


def truss_optimum(overrides, polish, spacing=7.0, w_th=0.7):
    """The MBB beam's SIMP layout drawn by hand as one graph design (chains of nodes about
    ``spacing`` elements apart along ``TRUSS_MEMBERS``, scaled with the mesh), polished like the
    search's designs: what the representation can express, apart from what the search finds.
    Returns ``graph_optimum``'s tuple."""
    task = make_task(config_lib.load(ROOT / "configs" / "mbb.toml", list(overrides)))
    mesh = task.problem.mesh
    sx, sy = mesh.width / 60.0, mesh.height / 20.0
    members = [([(mesh.x0 + x * sx, mesh.y0 + y * sy) for x, y in m], w_th)
               for m in TRUSS_MEMBERS]
    design = chain_design(task.space, members, spacing * sx)
    t0 = time.perf_counter()
    nodes, alive, f, sound, _ = jax.tree_util.tree_map(np.asarray, jax.jit(
        polisher(task, polish[0], rounds=polish[2]))(design.nodes, design.alive))
    f = float(f[0]) if sound[0] else np.inf
    return f, nodes[0], alive[0], task, time.perf_counter() - t0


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
    parser.add_argument("--gradient-steps", type=int, default=5,
                        help="gradient variant: Adam steps on every offspring")
    parser.add_argument("--polish-steps", type=int, default=125,
                        help="polish, memetic and truss variants: steps per final polish round")
    parser.add_argument("--polish-top", type=int, default=16,
                        help="designs polished at the end of the polish variant's run")
    parser.add_argument("--polish-rounds", type=int, default=2,
                        help="polish rounds, thinned nodes pruned between them")
    parser.add_argument("--polish-penal", type=float, default=None,
                        help="polish and memetic variants: final polish under this "
                             "task.cover_penal (default: the run's)")
    parser.add_argument("--memetic-every", type=int, default=40,
                        help="memetic variant: every this many generations the best designs "
                             "are polished and rejoin the search")
    parser.add_argument("--memetic-top", type=int, default=8,
                        help="designs polished at each memetic step")
    parser.add_argument("--memetic-steps", type=int, default=60,
                        help="polish steps of each memetic step (one round)")
    parser.add_argument("--variants", nargs="+", default=["plain", "polish", "memetic", "truss"],
                        choices=["plain", "gradient", "polish", "memetic", "truss"],
                        help="what to run (truss: MBB only, SIMP's layout drawn by hand as a "
                             "graph design and polished)")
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
    panel = next((v for v in ("memetic", "polish", "plain") if v in args.variants), None)
    for name in args.problems:
        none, polish = (0, 0, 0), (args.polish_steps, args.polish_top, args.polish_rounds)
        variants = []
        if "plain" in args.variants:
            variants.append(("plain", 0, args.generations, (0, 0, 1), none))
        if "gradient" in args.variants:
            s = args.gradient_steps
            variants.append((f"grad x{s}", s, max(1, args.generations // (1 + s)), (0, 0, 1),
                             none))
        if "polish" in args.variants:
            variants.append(("polish", 0, args.generations - -(-int(np.prod(polish)) // args.pop),
                             polish, none))
        if "memetic" in args.variants:
            memetic = (args.memetic_every, args.memetic_top, args.memetic_steps)
            variants.append(("memetic", 0, memetic_generations(args.generations, args.pop,
                                                               polish, memetic), polish, memetic))
        if "truss" in args.variants and name == "mbb":
            variants.append(("truss", 0, 0, (args.polish_steps, 1, args.polish_rounds), none))
        if any(gens < 1 for label, _, gens, _, _ in variants if label != "truss"):
            parser.error("the polish or memetic steps exceed the run's FEM solves")
        res = None
        for label, steps, gens, polish, memetic in variants:
            if label == "truss":
                f_graph, nodes, alive, task, t_graph = truss_optimum(args.set, polish)
            else:
                f_graph, nodes, alive, task, t_graph = graph_optimum(
                    name, gens, args.pop, args.seed, steps, args.set, polish, memetic,
                    args.polish_penal)
            if res is None:
                res = simp(with_penal(task.problem, 3.0), n_iter=args.simp_iter)
            ratio = f_graph / res.objective
            mesh = task.problem.mesh
            solves = (args.pop * (1 + gens * (1 + steps)) if gens else 0) + int(np.prod(polish))
            if memetic[0]:
                solves += (gens - 1) // memetic[0] * memetic[1] * (memetic[2] + 1)
            p_simp, p_graph, v_simp, v_graph = parts(task, nodes, alive, res.rho, args.refine)
            print(f"{name:>9} {f'{mesh.nelx}x{mesh.nely}':>6} {task.problem.volfrac:4.2f} "
                  f"{label:>9} {solves:10d} {res.objective:11.5g} {f_graph:11.5g} {ratio:6.3f} "
                  f"{res.seconds:7.1f} {t_graph:8.1f} | {'':>9}{p_simp:11.5g} {p_graph:11.5g} "
                  f"{p_graph / p_simp:6.3f} {v_simp:5.3f} {v_graph:5.3f}", flush=True)
            suffix = "" if label == "plain" else "_gradient" if steps else f"_{label}"
            title = (f"{name} ({label}): graph / SIMP {ratio:.2f}, as parts "
                     f"{p_graph / p_simp:.2f}")
            figure(task, nodes, alive, res.rho, title, out / f"topology_{name}{suffix}.png")
            if label == panel:
                rows.append((task, nodes, alive, res.rho, title))
    if rows:
        panels(rows, out / "topology_optima.png")


if __name__ == "__main__":
    main()
