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

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def main() -> None:
    import jax
    import jax.numpy as jnp

    from pdns_jax.runtime import config as config_lib
    from pdns_jax.tasks import make_task
    from pdns_jax.tasks.grasp import build_scenario

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="configs/grasp_small.toml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--designs", default="benchmarks/data/grasp_designs.npz")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    config = config_lib.load(args.config, args.set)
    task = make_task(config)
    saved = np.load(args.designs)
    nodes, alive = (jnp.asarray(saved[k][: args.n]) for k in ("nodes", "alive"))
    rho = jax.jit(jax.vmap(lambda n, a: task.body(task.design(n, a)[1])))(nodes, alive)
    print("| scenario | median every / admissible (s) | sum (s) | speed-up (median of ratios) "
          "| objective change |\n|---|---:|---:|---:|---:|")
    for spec, scenario in zip(config.scenario, task.scenarios, strict=True):
        every = build_scenario(spec, config.grasp, task.mesh, scenario.scene.material, None)
        runs = [jax.jit(lambda r, s=s: task.simulate(r[None], s)) for s in (every, scenario)]
        for run in runs:
            jax.block_until_ready(run(rho[0]))  # compile
        times = np.full((2, rho.shape[0]), np.inf)
        values = np.zeros((2, rho.shape[0]))
        for i in range(rho.shape[0]):
            for _ in range(args.repeats):
                for k, run in enumerate(runs):
                    t0 = time.perf_counter()
                    value = jax.block_until_ready(run(rho[i]))[0][0]
                    times[k, i] = min(times[k, i], time.perf_counter() - t0)
                    values[k, i] = float(value)
        change = np.abs(values[0] - values[1]).max() / max(np.abs(values[0]).max(), 1e-12)
        print(f"| {spec.name} | {np.median(times[0]):.3f} / {np.median(times[1]):.3f} | "
              f"{times[0].sum():.2f} / {times[1].sum():.2f} | "
              f"{np.median(times[0] / times[1]):.2f} | {change:.1e} |", flush=True)


if __name__ == "__main__":
    main()
