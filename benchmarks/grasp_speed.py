"""Wall time per design-scenario over a saved population of grasp designs, and the objectives
it gives: run it under two versions of the code on the same designs, then compare.

The population (``--designs``, made with ``--make`` if missing): the reference finger and
``--random`` random designs whose F and S are linked and whose volume is within the limit (the
designs a run simulates), drawn as the run's initial population is (``genotype.n_init`` alive
nodes). Each design is simulated alone in each scenario (jitted once per scenario, compile time
reported apart), ``--repeats`` times; the table gives medians.

Usage::

    PYTHONPATH=. python benchmarks/grasp_speed.py --make benchmarks/data/grasp_designs.npz
    PYTHONPATH=. python benchmarks/grasp_speed.py --designs benchmarks/data/grasp_designs.npz \\
        --config configs/grasp_small.toml --out new.json [--n 10]
    PYTHONPATH=/path/to/old/checkout python benchmarks/grasp_speed.py ... --out old.json
    python benchmarks/grasp_speed.py --compare old.json new.json
    PYTHONPATH=. python benchmarks/grasp_speed.py --population --cpu-devices 2 ...  # a run's way

Only the task API that every version has is used (``make_task``, ``reference_finger``,
``scenario_outputs``, ``Scenario.simulate``), so an older checkout runs the same script.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pdns_jax.tasks import make_task  # noqa: E402
from pdns_jax.tasks.grasp import reference_finger, scenario_outputs  # noqa: E402

try:  # the layer subpackages
    from pdns_jax.design.genotype import Population, random_population
    from pdns_jax.design.graph import reachable
    from pdns_jax.runtime import config as config_lib
except ModuleNotFoundError:  # a checkout of the flat layout, timed side by side with this one
    from pdns_jax.genotype import Population, random_population
    from pdns_jax.graph import reachable

    from pdns_jax import config as config_lib


def make_designs(path, config, n_random, seed):
    """Save the reference finger and ``n_random`` linked designs within the volume limit."""
    task = make_task(config)
    ref = reference_finger(task)
    sp = task.space

    @jax.jit
    def check(nodes, alive):
        graph, rho = task.design(nodes, alive)
        linked = reachable(graph.adjacency, jnp.arange(sp.n_max) == 0)[: sp.n_fixed].all()
        return linked & (rho.mean() <= task.volume_limit)

    nodes, alive = [np.asarray(ref.nodes[0])], [np.asarray(ref.alive[0])]
    key = jax.random.key(seed)
    while len(nodes) < n_random + 1:
        key, k = jax.random.split(key)
        pop = random_population(k, sp, 64, config.genotype.n_init)
        ok = np.asarray(jax.vmap(check)(pop.nodes, pop.alive))
        for i in np.flatnonzero(ok)[: n_random + 1 - len(nodes)]:
            nodes.append(np.asarray(pop.nodes[i]))
            alive.append(np.asarray(pop.alive[i]))
    np.savez_compressed(path, nodes=np.stack(nodes), alive=np.stack(alive))
    print(f"saved {len(nodes)} designs (reference finger first) to {path}")


def simulated_densities(task, nodes, alive):
    """``[B, nely, nelx]`` densities of saved designs as the task simulates them."""
    raster = jax.jit(jax.vmap(lambda n, a: task.design(n, a)[1]))
    rho = raster(jnp.asarray(nodes), jnp.asarray(alive))
    if hasattr(task, "body"):  # the simulated body (islands dropped) where the version has it
        rho = jax.jit(jax.vmap(task.body))(rho)
    return rho


def time_scenarios(task, rho, repeats=1, label=""):
    """Each design of ``rho`` simulated alone in each scenario (jitted once per scenario):
    ``{scenario: {"compile": s, "designs": [{value, status, iterations, rows, time}]}}``,
    times the median of ``repeats``."""
    out = {}
    for sc in task.scenarios:
        f = jax.jit(lambda r, sc=sc: scenario_outputs(sc, sc.simulate(r, jnp.asarray(sc.path))))
        t = time.perf_counter()
        jax.block_until_ready(f(rho[0]))
        first = time.perf_counter() - t
        rows = []
        for i in range(rho.shape[0]):
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                value, status, hist = jax.block_until_ready(f(rho[i]))
                times.append(time.perf_counter() - t)
            t_rows = np.asarray(hist.get("t", np.arange(len(hist["iterations"]))))
            rows.append({"value": float(value), "status": int(status),
                         "iterations": int(np.sum(hist["iterations"])),
                         "rows": int(np.count_nonzero(np.diff(t_rows) > 0) + 1),
                         "time": float(np.median(times))})
        med = float(np.median([r["time"] for r in rows]))
        out[sc.name] = {"compile": first - rows[0]["time"], "designs": rows}
        print(f"{label}{sc.name}: compile {first - rows[0]['time']:.1f} s, median {med:.3f} s "
              f"per design, iterations {[r['iterations'] for r in rows]}", flush=True)
    return out


def measure(args):
    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    saved = np.load(args.designs)
    rho = simulated_densities(task, saved["nodes"][: args.n], saved["alive"][: args.n])
    out = {"machine": f"{platform.machine()} {os.cpu_count()} cores", "jax": jax.__version__,
           "config": args.config, "set": args.set, "load_start": os.getloadavg()[0]}
    out["scenarios"] = time_scenarios(task, rho, args.repeats)
    out["load_end"] = os.getloadavg()[0]
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)


def measure_population(args):
    """The run's own evaluation (``pdns_jax.run.evaluator``: every scenario, the batch split
    over the devices) of the saved designs as one population, ``--repeats`` times."""
    if args.cpu_devices is not None:
        from pdns_jax.runtime.parallel import use_cpu_devices

        use_cpu_devices(args.cpu_devices)
    from pdns_jax.run import evaluator

    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    saved = np.load(args.designs)
    pop = Population(jnp.asarray(saved["nodes"][: args.n]), jnp.asarray(saved["alive"][: args.n]))
    from benchmarks.common import timed_repeats

    ev, first, times = timed_repeats(evaluator(task), pop, args.repeats)
    n_sims = pop.nodes.shape[0] * len(task.scenarios)
    out = {"machine": f"{platform.machine()} {os.cpu_count()} cores", "jax": jax.__version__,
           "config": args.config, "set": args.set, "devices": jax.device_count(),
           "designs": pop.nodes.shape[0], "scenarios": len(task.scenarios), "times": times,
           "compile": first - float(np.median(times)),
           "per_design_scenario": float(np.median(times)) / n_sims,
           "objectives": np.asarray(ev.objectives).tolist(), "load": os.getloadavg()[0]}
    print(f"{jax.device_count()} devices: {pop.nodes.shape[0]} designs x "
          f"{len(task.scenarios)} scenarios in {np.median(times):.1f} s (median of "
          f"{args.repeats}; compile {out['compile']:.0f} s): {out['per_design_scenario']:.3f} s "
          f"per design-scenario", flush=True)
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)


def compare(old_path, new_path):
    old, new = (json.load(open(p)) for p in (old_path, new_path))
    print(f"# {old_path} -> {new_path}; {new['machine']}, jax {new['jax']}; load "
          f"{old['load_start']:.1f}-{old['load_end']:.1f} / {new['load_start']:.1f}-"
          f"{new['load_end']:.1f}")
    print("| scenario | designs | old median (s) | new median (s) | speed-up (median of "
          "ratios) | old / new compile (s) | iterations old / new | max objective change |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, o in old["scenarios"].items():
        n = new["scenarios"][name]
        a, b = o["designs"], n["designs"][: len(o["designs"])]
        ratio = np.median([x["time"] / y["time"] for x, y in zip(a, b, strict=True)])
        scale = max(max(abs(x["value"]) for x in a), 1e-12)
        change = max(abs(x["value"] - y["value"]) for x, y in zip(a, b, strict=True)) / scale
        print(f"| {name} | {len(a)} | {np.median([x['time'] for x in a]):.3f} | "
              f"{np.median([y['time'] for y in b]):.3f} | {ratio:.2f} | {o['compile']:.0f} / "
              f"{n['compile']:.0f} | {sum(x['iterations'] for x in a)} / "
              f"{sum(y['iterations'] for y in b)} | {change:.1e} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--make", help="write a design file here and stop")
    ap.add_argument("--random", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--designs", default="benchmarks/data/grasp_designs.npz")
    ap.add_argument("--config", default="configs/grasp_small.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--n", type=int, default=None, help="first n designs only")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default="grasp_speed.json")
    ap.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"))
    ap.add_argument("--population", action="store_true",
                    help="time the run's evaluation of the designs as one population")
    ap.add_argument("--cpu-devices", type=int, default=None,
                    help="with --population: CPU devices to split it over (0: one per core)")
    args = ap.parse_args()
    if args.compare:
        compare(*args.compare)
    elif args.population:
        measure_population(args)
    elif args.make:
        make_designs(args.make, config_lib.load(args.config, args.set), args.random, args.seed)
    else:
        measure(args)


if __name__ == "__main__":
    main()
