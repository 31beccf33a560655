"""The finite-strain part on the admissible elements against every element, side by side in
one process: each grasp scenario is built twice (``material_elements`` the region's elements,
as a grasp task builds it, and ``None``: every element, as the code before computed it), and
the saved designs are simulated alternately, the faster of ``--repeats`` runs each.

Usage::

    PYTHONPATH=. python benchmarks/elastic_subset.py [--config configs/grasp_small.toml] \\
        [--designs benchmarks/data/grasp_designs.npz] [--n 10]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from common import saved_bodies, side_by_side, side_by_side_parser  # noqa: E402  (benchmarks/)


def main() -> None:
    import jax

    from pdns_jax.runtime import config as config_lib
    from pdns_jax.tasks import make_task
    from pdns_jax.tasks.grasp import build_scenario

    args = side_by_side_parser(__doc__, n=10).parse_args()
    jax.config.update("jax_enable_x64", True)
    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    rho = saved_bodies(task, args.designs, args.n)
    print("| scenario | median every / admissible (s) | sum (s) | speed-up (median of ratios) "
          "| objective change |\n|---|---:|---:|---:|---:|")
    for spec, scenario in zip(config.scenario, task.scenarios, strict=True):
        every = build_scenario(spec, config.grasp, task.mesh, scenario.scene.material, None)
        runs = [jax.jit(lambda r, s=s: task.simulate(r[None], s)) for s in (every, scenario)]
        times, values, _ = side_by_side(runs, rho, args.repeats)
        change = np.abs(values[0] - values[1]).max() / max(np.abs(values[0]).max(), 1e-12)
        print(f"| {spec.name} | {np.median(times[0]):.3f} / {np.median(times[1]):.3f} | "
              f"{times[0].sum():.2f} / {times[1].sum():.2f} | "
              f"{np.median(times[0] / times[1]):.2f} | {change:.1e} |", flush=True)


if __name__ == "__main__":
    main()
