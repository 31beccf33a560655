"""A logged generation's front simulated again on a fine mesh: how far the search mesh is.

Reads a run folder (finished or running), takes the feasible front of one logged generation
(the last by default), simulates up to ``--max-designs`` of its designs (each objective's best
first) on the fine mesh the ``--set fidelity.*`` settings describe, as a run with ``[fidelity]``
would (the compile timed apart), and prints and saves the statistics of
``pdns_jax.analysis.fidelity`` with the time the fine evaluation took against the search's time
per generation.

Usage::

    PYTHONPATH=. python benchmarks/fidelity_front.py RUN_DIR \\
        --set fidelity.final_nelx=100 --set fidelity.final_nely=52 \\
        --set 'fidelity.final_set=["grasp.soft_radial=16"]' --max-designs 16 --out FILE.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pdns_jax.runtime.parallel import use_cpu_devices  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir")
    parser.add_argument("--generation", type=int, default=None, help="default: the last")
    parser.add_argument("--set", action="append", default=[], help="fidelity.* settings")
    parser.add_argument("--max-designs", type=int, default=16)
    parser.add_argument("--out", default=None, help="JSON file for the figures")
    parser.add_argument("--recompute-coarse", action="store_true",
                        help="simulate the designs on the search mesh too, with this code")
    args = parser.parse_args()
    use_cpu_devices(0)

    import jax

    from pdns_jax.analysis.analyse import feasible_population, nondominated
    from pdns_jax.analysis.fidelity import fidelity_lines, fidelity_stats
    from pdns_jax.design.genotype import Population
    from pdns_jax.run import evaluator
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.runtime.results import load
    from pdns_jax.tasks.fidelity import FineEvaluation, distinct_front, select_front

    run_dir = Path(args.run_dir)
    config = config_lib.load(run_dir / "config.toml",
                             [*args.set, f"fidelity.max_designs={args.max_designs}"])
    res = load(run_dir)
    gens = res["generations"]
    rec = gens[-1] if args.generation is None else next(
        g for g in gens if g["generation"] == args.generation)
    f = np.asarray(rec["objectives"], float)
    feasible = feasible_population(rec)
    front = np.zeros(len(f), bool)
    front[feasible] = nondominated(f[feasible])
    index = select_front(f, distinct_front(rec["nodes"], rec["alive"], front),
                         args.max_designs)
    fine = FineEvaluation(config, evaluator)
    pop = Population(np.asarray(rec["nodes"])[index], np.asarray(rec["alive"])[index])
    # the compile apart: one call on bare boundary nodes (nothing to simulate)
    t0 = time.perf_counter()
    fine.objectives(Population(pop.nodes[:1], pop.alive[:1] & fine.task.space.fixed_mask))
    compile_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    fine_f, status = fine.objectives(pop)
    seconds = time.perf_counter() - t0
    if args.out:  # kept at once: the rest is minutes more
        np.savez(Path(args.out).with_suffix(".npz"), index=index, logged=f[index], fine=fine_f,
                 fine_status=status, fine_seconds=seconds)
    names = [str(n) for n in fine.task.objective_names]
    coarse = f[index]
    if args.recompute_coarse:  # the search mesh with this code (the run may be older)
        same = config_lib.load(run_dir / "config.toml", [
            f"fidelity.final_nelx={config.task.nelx}", f"fidelity.final_nely={config.task.nely}",
            f"fidelity.max_designs={args.max_designs}"])
        coarse, coarse_status = FineEvaluation(same, evaluator).objectives(pop)
        same_code = fidelity_stats(f[index], coarse, names)
        print("the run's logged values against this code's on the search mesh:")
        for name, o in same_code["objectives"].items():
            print(f"  {name}: median {o['median_error']:.2e}, worst {o['worst_error']:.2e}")
        changed = np.flatnonzero(np.any(coarse != f[index], axis=1)).tolist()
        print(f"  designs whose values changed: {changed}; statuses now "
              f"{np.asarray(coarse_status).tolist()}")
    stats = fidelity_stats(coarse, fine_f, names, status)
    stats.update(generation=int(rec["generation"]), index=index.tolist(),
                 front_size=int(front.sum()),
                 logged=f[index].tolist(), coarse=np.asarray(coarse).tolist(),
                 fine=fine_f.tolist(), fine_status=status.tolist(),
                 fine_seconds=seconds, compile_seconds=compile_seconds, devices=jax.device_count(),
                 machine=f"{platform.machine()} {os.cpu_count()} cores", jax=jax.__version__,
                 search_mesh=[config.task.nelx, config.task.nely],
                 fine_mesh=[fine.config.task.nelx, fine.config.task.nely],
                 load_end=os.getloadavg()[0])
    times = [g["time"] for g in gens]
    if len(times) > 2:
        stats["search_seconds_per_generation"] = float(np.median(np.diff(times)[1:]))
    for line in fidelity_lines([stats]):
        print(line)
    print(f"fine evaluation of {len(index)} designs: {seconds:.0f} s (compile apart: "
          f"{compile_seconds:.0f} s), "
          f"search: {stats.get('search_seconds_per_generation', float('nan')):.0f} s per "
          "generation (median of the logged ones after the first)")
    if args.out:
        Path(args.out).write_text(json.dumps(stats, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
