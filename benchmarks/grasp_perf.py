"""Cost of the grasp task: wall time per design-scenario, Newton iterations per step, the
share of rasterisation and linear solves, batching, and what each effect costs.

The reference finger (``pdns_jax.tasks.grasp.reference_finger``) in each scenario of a grasp
config (default ``configs/grasp_4obj.toml``: 0.5 mm mesh, the paper's load paths). For each
scenario: compile time, warm time of one simulation, Newton iterations, time per iteration,
and the time of the body's elastic tangent plus one banded Cholesky solve with it (what every
iteration does once, contact aside); then ``--batch`` copies through ``GraspTask.simulate``
(``lax.map`` on one CPU); with ``--effects``, scenario f1 with each effect switched off or on.

Usage::

    PYTHONPATH=. python benchmarks/grasp_perf.py [--config configs/grasp_4obj.toml] \
        [--set task.nelx=50 ...] [--scenarios f1,f4] [--batch 4] [--effects]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pdns_jax.runtime import config as config_lib  # noqa: E402
from pdns_jax.tasks import make_task  # noqa: E402
from pdns_jax.tasks.grasp import build_scenario, reference_finger  # noqa: E402


def _timed(fn, *args, repeats=2):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t)
    return out, first, float(np.median(runs))


def linear_solve_time(scenario, rho):
    """Median time (s) of the body's elastic element Hessians plus one banded Cholesky solve
    with them, at rest: the part of every Newton iteration that does not depend on contact."""
    from fem_jax.hyperelastic import ElasticTerm
    from fem_jax.solvers import solve_spd

    scene = scenario.scene
    term = ElasticTerm.create(scene.mesh, scene.material, scene.void)
    data = {"densities": rho}
    u = jnp.zeros(scene.mesh.n_dofs)
    fixed = jnp.asarray(scene.dirichlet) | ~term.active_dofs(data)

    @jax.jit
    def solve(u):
        ke = term.element_hessians(u, data)
        return solve_spd(scene.mesh, ke, fixed, jnp.ones_like(u), jnp.zeros_like(u))[0]

    return _timed(solve, u, repeats=5)[2]


def simulate_one(scenario, rho):
    sim = jax.jit(lambda r: scenario.simulate(r, jnp.asarray(scenario.path)))
    hist, first, warm = _timed(sim, rho)
    return hist, first - warm, warm


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/grasp_4obj.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--scenarios", default="")
    ap.add_argument("--batch", type=int, default=0)
    ap.add_argument("--effects", action="store_true")
    args = ap.parse_args()
    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    ref = reference_finger(task)
    raster = jax.jit(jax.vmap(lambda n, a: task.design(n, a)[1]))
    rho, _, t_raster = _timed(raster, ref.nodes, ref.alive, repeats=5)
    rho = rho[0]
    mesh = task.mesh
    print(f"# {datetime.date.today()} {platform.machine()} {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.1f}, jax {jax.__version__} {jax.default_backend()}; mesh "
          f"{mesh.nelx}x{mesh.nely} ({mesh.n_elements} elements), reference finger V = "
          f"{float(rho.mean()):.3f}; rasterisation {t_raster * 1e3:.1f} ms per design")
    t_lin = linear_solve_time(task.scenarios[0], rho)
    print(f"body tangent + banded Cholesky solve: {t_lin * 1e3:.1f} ms")
    chosen = [s for s in task.scenarios if not args.scenarios or s.name in args.scenarios]
    print("\n| scenario | steps | compile (s) | run (s) | Newton iterations | ms / iteration "
          "| body tangent + solve share | status |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    total = 0.0
    for sc in chosen:
        hist, compile_s, warm = simulate_one(sc, rho)
        iters = int(np.sum(hist.iterations))
        total += warm
        print(f"| {sc.name} | {sc.n_steps} | {compile_s:.1f} | {warm:.2f} | {iters} "
              f"({np.asarray(hist.iterations).tolist()}) | {warm / max(iters, 1) * 1e3:.1f} | "
              f"{min(t_lin * iters / warm, 1.0):.0%} | {int(hist.status)} |", flush=True)
    print(f"\nall chosen scenarios, one design: {total:.1f} s")
    if args.batch:
        rhos = jnp.stack([rho] * args.batch)
        for sc in chosen:
            f = jax.jit(lambda r, sc=sc: task.simulate(r, sc))
            _, _, warm = _timed(f, rhos, repeats=1)
            print(f"{sc.name}: batch of {args.batch} ({'lax.map' if task.fem_batch else 'vmap'})"
                  f" {warm:.2f} s, {warm / args.batch:.2f} s per design", flush=True)
    if args.effects:
        base = next(s for s in config.scenario if s.name == "f1")
        variants = [
            ("no contact", dict(contact=False)),
            ("contact, frictionless", dict(friction=False)),
            ("contact + friction (f1)", {}),
            ("soft object + friction", dict(soft=True)),
            ("contact + friction + inertia", dict(inertia=True)),
        ]
        print("\n| effects (f1 set-up) | compile (s) | run (s) | Newton iterations "
              "| ms / iteration | status |")
        print("|---|---:|---:|---:|---:|---:|")
        material = task.scenarios[0].scene.material
        for label, change in variants:
            spec = dataclasses.replace(base, **change)
            sc = build_scenario(spec, config.grasp, mesh, material)
            hist, compile_s, warm = simulate_one(sc, rho)
            iters = int(np.sum(hist.iterations))
            print(f"| {label} | {compile_s:.1f} | {warm:.2f} | {iters} | "
                  f"{warm / max(iters, 1) * 1e3:.1f} | {int(hist.status)} |", flush=True)
        print("| self-contact | not implemented (a scene asking for it is a config error) |")


if __name__ == "__main__":
    main()
