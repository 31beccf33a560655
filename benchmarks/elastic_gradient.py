"""The closed-form elastic gradient against autodiff's reverse pass, side by side in one
process: each grasp scenario is traced twice, once with ``ElasticTerm.energy`` differentiated
by autodiff of its element energies (the code before) and once as it is (the closed-form
``ElasticTerm.gradient``), and the saved designs are simulated alternately, the faster of
``--repeats`` runs each.

Usage::

    PYTHONPATH=. python benchmarks/elastic_gradient.py [--config configs/grasp_small.toml] \\
        [--designs benchmarks/data/grasp_designs.npz] [--n 8] [--scenarios f1,f2,f4]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from common import saved_bodies, side_by_side, side_by_side_parser  # noqa: E402  (benchmarks/)


def main() -> None:
    import jax

    from fem_jax.hyperelastic import ElasticTerm
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.tasks import make_task

    ap = side_by_side_parser(__doc__, n=8)
    ap.add_argument("--scenarios", help="comma-separated scenario names (all)")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    rho = saved_bodies(task, args.designs, args.n)
    wanted = args.scenarios.split(",") if args.scenarios else None
    closed_form = ElasticTerm.energy

    def autodiff_energy(term, u, data):  # the energy as it was: no custom derivative
        return term._energy_of(u, term._rho(data))

    print("| scenario | median autodiff / closed form (s) | sum (s) | speed-up (median of "
          "ratios) | Newton iterations | objective change |\n|---|---:|---:|---:|---:|---:|")
    for scenario in task.scenarios:
        if wanted and scenario.name not in wanted:
            continue
        runs = []
        for energy in (autodiff_energy, closed_form):
            ElasticTerm.energy = energy  # traced and compiled now, kept by the jitted program
            run = jax.jit(lambda r, s=scenario: task.simulate(r[None], s))
            jax.block_until_ready(run(rho[0]))
            runs.append(run)
        ElasticTerm.energy = closed_form
        times, values, iterations = side_by_side(runs, rho, args.repeats)
        change = np.abs(values[0] - values[1]).max() / max(np.abs(values[0]).max(), 1e-12)
        print(f"| {scenario.name} | {np.median(times[0]):.3f} / {np.median(times[1]):.3f} | "
              f"{times[0].sum():.2f} / {times[1].sum():.2f} | "
              f"{np.median(times[0] / times[1]):.2f} | {iterations[0].sum()} / "
              f"{iterations[1].sum()} | {change:.1e} |", flush=True)


if __name__ == "__main__":
    main()
