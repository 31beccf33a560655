"""Pareto Dominated Novelty Search against pymoo's NSGA-II on ZDT1 and DTLZ2 (4 objectives).

Same evaluation budget for both (pymoo counts the initial population as generation 1, so PDNS
runs ``n_gen - 1`` generations after its initial population), several seeds, exact hypervolume
(moocore) against the reference point 1.1 in every objective, descriptor diversity (mean
pairwise distance of the final population, in objective space and in decision space), wall time.
PDNS runs with two descriptor choices: the objective vector ('obj') and the decision vector ('x').

    PYTHONPATH=. python benchmarks/pdns_vs_nsga2.py --seeds 3 --plot docs/figures/pdns_vs_nsga2.png
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import pdns_jax  # noqa: F401  (float64)
from pdns_jax.search.benchmark_problems import dtlz2, dtlz2_optimal_hypervolume, zdt1
from pdns_jax.search.engine import PDNS
from pdns_jax.search.metrics import hypervolume, mean_pairwise_distance
from pdns_jax.search.operators import real_variation

PROBLEMS = {
    # name: (n_var, n_obj, pop, n_gen, jax function, optimal hypervolume at ref 1.1)
    "zdt1": (30, 2, 100, 250, zdt1, 1.21 - 1.0 / 3.0),
    "dtlz2": (12, 4, 300, 200, lambda x: dtlz2(x, 4), dtlz2_optimal_hypervolume(4)),
}
LOG_EVERY = 10


_SETUPS: dict = {}


def setup(name, descriptor, kappa, k, tiebreak, epsilon):
    """One engine and evaluation per configuration, so later seeds reuse the compiled scan."""
    key = (name, descriptor, kappa, k, tiebreak, epsilon)
    if key not in _SETUPS:
        n_var, _, pop, _, fn, _ = PROBLEMS[name]

        def evaluate(x):
            f = fn(x)
            return f, (f if descriptor == "obj" else x), None

        variation = real_variation(np.zeros(n_var), np.ones(n_var))
        engine = PDNS(
            pop_size=pop,
            variation=variation,
            kappa=kappa,
            k=k,
            tiebreak_space=tiebreak,
            epsilon=epsilon,
        )
        _SETUPS[key] = (engine, evaluate)
    return _SETUPS[key]


def run_pdns(name, seed, descriptor, kappa, k, tiebreak, epsilon):
    n_var, m, pop, n_gen, _, _ = PROBLEMS[name]
    ref = np.full(m, 1.1)
    engine, evaluate = setup(name, descriptor, kappa, k, tiebreak, epsilon)
    key = jax.random.key(seed)
    t0 = time.perf_counter()
    state = engine.init(key, jax.random.uniform(jax.random.fold_in(key, 1), (pop, n_var)), evaluate)
    curve = [(int(state.n_evals), hypervolume(np.asarray(state.objectives), ref))]
    hv_time = [0.0]

    def log(s, _m):
        jax.block_until_ready(s)  # the generations themselves are not logging time
        t = time.perf_counter()
        curve.append((int(s.n_evals), hypervolume(np.asarray(s.objectives), ref)))
        hv_time[0] += time.perf_counter() - t

    state, _ = engine.run(state, evaluate, n_gen - 1, log_every=LOG_EVERY, callback=log)
    jax.block_until_ready(state)
    wall = time.perf_counter() - t0 - hv_time[0]
    f, x = np.asarray(state.objectives), np.asarray(state.genotypes)
    return dict(
        curve=curve,
        hv=curve[-1][1],
        time=wall,
        evals=int(state.n_evals),
        div_f=float(mean_pairwise_distance(f)),
        div_x=float(mean_pairwise_distance(x)),
    )


def run_nsga2(name, seed):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.optimize import minimize
    from pymoo.problems import get_problem

    n_var, m, pop, n_gen, _, _ = PROBLEMS[name]
    ref = np.full(m, 1.1)
    problem = get_problem("zdt1") if name == "zdt1" else get_problem("dtlz2", n_var=n_var, n_obj=m)
    curve, hv_time = [], [0.0]

    def log(alg):
        if alg.n_gen % LOG_EVERY == 1 or alg.n_gen == n_gen:
            t = time.perf_counter()
            curve.append((alg.evaluator.n_eval, hypervolume(alg.pop.get("F"), ref)))
            hv_time[0] += time.perf_counter() - t

    t0 = time.perf_counter()
    res = minimize(problem, NSGA2(pop_size=pop), ("n_gen", n_gen), seed=seed, callback=log)
    wall = time.perf_counter() - t0 - hv_time[0]
    f, x = res.pop.get("F"), res.pop.get("X")
    return dict(
        curve=curve,
        hv=hypervolume(f, ref),
        time=wall,
        evals=int(res.algorithm.evaluator.n_eval),
        div_f=float(mean_pairwise_distance(f)),
        div_x=float(mean_pairwise_distance(x)),
    )


def summary(vals):
    v = np.asarray(vals)
    return f"{np.median(v):.4f} [{v.min():.4f}, {v.max():.4f}]"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="*", default=list(PROBLEMS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument(
        "--variants",
        nargs="*",
        default=[
            "obj/descriptors/0",
            "obj/descriptors/0.01",
            "x/descriptors/0",
            "x/objectives/0",
            "x/objectives/0.01",
        ],
        help="PDNS variants DESCRIPTOR/TIEBREAK/EPSILON: descriptor 'obj' or 'x', over-full "
        "front thinned in 'descriptors' or 'objectives' space, epsilon-dominance step (0: off)",
    )
    ap.add_argument(
        "--kappa",
        type=json.loads,
        default={"zdt1": 16, "dtlz2": 2},
        help='tournament size per problem, JSON, e.g. \'{"zdt1": 16, "dtlz2": 2}\'',
    )
    ap.add_argument("--k", type=int, default=3)
    ap.add_argument("--json", default=None, help="write all results here")
    ap.add_argument("--plot", default=None, help="write the hypervolume curves here (png)")
    a = ap.parse_args()
    print(
        f"# {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, jax {jax.__version__}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )
    results = {}
    for name in a.problems:
        results[name] = {}
        for variant in a.variants:
            d, tb, eps = variant.split("/")
            label = f"PDNS (desc {d}, tie-break {tb[:3]}, eps {eps}, kappa={a.kappa[name]})"
            results[name][label] = [
                run_pdns(name, s, d, a.kappa[name], a.k, tb, float(eps)) for s in range(a.seeds)
            ]
            print(f"  {name} {label} done", flush=True)
        results[name]["NSGA-II (pymoo)"] = [run_nsga2(name, s) for s in range(a.seeds)]
        print(f"  {name} NSGA-II done", flush=True)
    print(
        "\n| problem | algorithm | evals | HV median [min, max] | HV optimum | diversity f | "
        "diversity x | time s, seed 0 | time s, later seeds |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, per in results.items():
        for label, runs in per.items():
            print(
                f"| {name} | {label} | {runs[0]['evals']} | {summary([r['hv'] for r in runs])} | "
                f"{PROBLEMS[name][5]:.5f} | {np.median([r['div_f'] for r in runs]):.4f} | "
                f"{np.median([r['div_x'] for r in runs]):.4f} | "
                f"{runs[0]['time']:.2f} | "
                f"{np.median([r['time'] for r in runs[1:]]) if len(runs) > 1 else np.nan:.2f} |"
            )
    print(
        "\n(time: wall clock of the whole run, hypervolume logging excluded; PDNS seed 0 "
        "includes the jit compilation, later seeds reuse it)"
    )
    print(f"load after: {os.getloadavg()[0]:.2f}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(results, fh)
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4.2))
        for ax, (name, per) in zip(np.atleast_1d(axes), results.items(), strict=True):
            for label, runs in per.items():
                ev = np.asarray([e for e, _ in runs[0]["curve"]])
                hv = np.asarray([[h for _, h in r["curve"]] for r in runs])
                (line,) = ax.plot(ev, np.median(hv, 0), label=label)
                ax.fill_between(ev, hv.min(0), hv.max(0), color=line.get_color(), alpha=0.2)
            ax.axhline(PROBLEMS[name][5], color="k", ls=":", lw=1, label="optimum")
            ax.set(
                title=f"{name} ({PROBLEMS[name][1]} objectives)",
                xlabel="evaluations",
                ylabel="hypervolume (ref 1.1)",
            )
            ax.set_ylim(0.5 * PROBLEMS[name][5], 1.02 * PROBLEMS[name][5])
            ax.legend(fontsize=8)
        fig.tight_layout()
        os.makedirs(os.path.dirname(a.plot) or ".", exist_ok=True)
        fig.savefig(a.plot, dpi=120)
        print(f"plot: {a.plot}")


if __name__ == "__main__":
    main()
