"""Generation overhead of Pareto Dominated Novelty Search (evaluation excluded), jitted on CPU.

Times selection, variation, competition fitness and truncation for the graph genotype, the whole
generation (``PDNS.step`` with a negligible evaluation), compile time separately from run time;
competition fitness alone at large N with peak temporary memory; pymoo NSGA-II's algorithm time
per generation at the same N and m for comparison.

    PYTHONPATH=. python benchmarks/pdns_overhead.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import pdns_jax  # noqa: F401  (float64)
from pdns_jax.design.genotype import DesignSpace, random_population
from pdns_jax.search.competition import competition_fitness, truncate
from pdns_jax.search.engine import PDNS
from pdns_jax.search.operators import graph_variation
from pdns_jax.search.selection import tournament


def timed(fn, *args, repeats=5, number=20):
    """(compile_s, best run_s per call) of a jitted function."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(number):
            out = fn(*args)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t) / number)
    return compile_s, best


def synthetic_eval(m, d, regime, space):
    """Cheap deterministic evaluation of a graph population: random projections of its genes.

    ``regime='random'``: objectives are projections (small non-dominated set);
    ``'sphere'``: objectives lie on the unit sphere's positive orthant (every point is
    non-dominated, so each generation prunes an over-full front).
    """
    rng = np.random.default_rng(0)
    w_f = jnp.asarray(rng.normal(size=(space.n_max * 4, m)))
    w_d = jnp.asarray(rng.normal(size=(space.n_max * 4, d)))

    def evaluate(pop):
        z = (pop.nodes * pop.alive[..., None]).reshape(pop.nodes.shape[0], -1)
        f = z @ w_f
        if regime == "sphere":
            f = jnp.abs(f) / jnp.linalg.norm(f, axis=1, keepdims=True)
        return f, jnp.tanh(z @ w_d), None

    return evaluate


def generation_overhead(n, m, d, n_max, regime):
    space = DesignSpace.with_fixed_points(n_max, (0.0, 50.0, 0.0, 20.0), [(0.0, 0.0), (0.0, 20.0)])
    evaluate = synthetic_eval(m, d, regime, space)
    engine = PDNS(pop_size=n, variation=graph_variation(space), kappa=2, k=3)
    pop = random_population(jax.random.key(0), space, n, 8)
    state = engine.init(jax.random.key(1), pop, evaluate)
    step = jax.jit(lambda s: engine.step(s, evaluate)[0])
    rows = {}
    rows["generation (step)"] = timed(step, state)
    rows["evaluation (excluded)"] = timed(jax.jit(evaluate), pop)
    key = jax.random.key(2)
    rows["selection"] = timed(
        jax.jit(lambda k, f: tournament(k, f, n_select=n, kappa=2)), key, state.objectives
    )
    rows["variation"] = timed(jax.jit(engine.variation), key, pop)
    off = engine.ask(key, state)
    f2, d2, _ = evaluate(off)
    fa = jnp.concatenate([state.objectives, f2])
    da = jnp.concatenate([state.descriptors, d2])
    rows["competition fitness (2N)"] = timed(
        jax.jit(lambda f, d: competition_fitness(f, d, k=3)), fa, da
    )
    rows["truncation incl. fitness"] = timed(
        jax.jit(lambda f, d: truncate(f, d, None, n, k=3)[0]), fa, da
    )
    n_front = int(jnp.isinf(competition_fitness(fa, da, k=3)).sum())
    return rows, n_front


def fitness_scaling(sizes, m, d):
    out = []
    for n in sizes:
        rng = np.random.default_rng(n)
        f = jnp.asarray(rng.random((n, m)))
        desc = jnp.asarray(rng.random((n, d)))
        fn = jax.jit(lambda a, b: competition_fitness(a, b, k=3))
        mem = fn.lower(f, desc).compile().memory_analysis()
        temp = getattr(mem, "temp_size_in_bytes", float("nan")) if mem is not None else float("nan")
        c, r = timed(fn, f, desc, repeats=2 if n > 4096 else 3, number=1 if n > 4096 else 3)
        out.append((n, c, r, temp / 2**20))
    return out


def nsga2_overhead(n, m, n_var, n_gen):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.optimize import minimize
    from pymoo.problems import get_problem

    problem = get_problem("dtlz2", n_var=n_var, n_obj=m)
    x = np.random.default_rng(0).random((n, n_var))
    t = time.perf_counter()
    for _ in range(20):
        problem.evaluate(x)
    eval_s = (time.perf_counter() - t) / 20
    t = time.perf_counter()
    minimize(problem, NSGA2(pop_size=n), ("n_gen", n_gen), seed=0)
    total = (time.perf_counter() - t) / n_gen
    return total - eval_s, eval_s


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--m", type=int, default=4)
    ap.add_argument("--d", type=int, default=10)
    ap.add_argument("--n-max", type=int, default=32)
    ap.add_argument("--sizes", type=int, nargs="*", default=[1024, 4096, 16384])
    ap.add_argument("--nsga2-gens", type=int, default=30)
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    a = ap.parse_args()
    if a.quick:
        a.sizes, a.nsga2_gens = [1024], 5
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.2f}, jax {jax.__version__} {jax.default_backend()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )
    print(
        f"\n## Generation overhead: N = {a.n} (+{a.n} offspring), m = {a.m}, d = {a.d}, "
        f"n_max = {a.n_max}"
    )
    for regime in ("random", "sphere"):
        rows, n_front = generation_overhead(a.n, a.m, a.d, a.n_max, regime)
        print(f"\n### objectives '{regime}' (non-dominated in the augmented 2N: {n_front})")
        print(f"| {'part':28s} | compile s | run ms |")
        print(f"|{'-' * 30}|-----------|--------|")
        for name, (c, r) in rows.items():
            print(f"| {name:28s} | {c:9.2f} | {1e3 * r:6.3f} |")
    print(f"\n## Competition fitness alone (m = {a.m}, d = {a.d}, k = 3)")
    print("| N | compile s | run ms | temp memory MiB |")
    print("|---|-----------|--------|-----------------|")
    for n, c, r, mib in fitness_scaling(a.sizes, a.m, a.d):
        print(f"| {n} | {c:.2f} | {1e3 * r:.1f} | {mib:.0f} |")
    alg, ev = nsga2_overhead(a.n, a.m, 12, a.nsga2_gens)
    print(f"\n## pymoo NSGA-II, N = {a.n}, m = {a.m}, DTLZ2 12 vars, {a.nsga2_gens} generations")
    print(
        f"algorithm time per generation: {1e3 * alg:.1f} ms (evaluation {1e3 * ev:.2f} ms excluded)"
    )
    print(f"\nload after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
