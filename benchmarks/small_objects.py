"""How often do the designs a run starts from touch, and hold, the small objects?

Draws designs as a run's initial population is drawn (``genotype.init``: uniform, or chains
between the boundary-condition nodes; ``genotype.hooks``: a share drawn as hooks behind the
objects; ``genotype.n_init`` alive nodes), keeps those a run
simulates (F and S linked, volume within the limit) and simulates each in the chosen scenarios
(default the small soft disc f3 and the pin f4) with the run's own evaluation. Per design it
records the objective, the solver status, whether the design touched the object (a contact
force above zero at any row of the history), the closest approach (``min_distance``) and the
gap between the undeformed material and the object (the elements with material, centre to
outline). Results are appended to ``--out`` (npz) after every batch, and a second call with the
same ``--out`` continues from there (so an interrupted sample loses one batch at most).

Usage::

    PYTHONPATH=. python benchmarks/small_objects.py --config configs/grasp_4obj.toml \\
        --set task.nelx=50 --set task.nely=26 --set grasp.soft_radial=6 \\
        --n 1000 --out benchmarks/results/small_objects_uniform.npz
    PYTHONPATH=. python benchmarks/small_objects.py \
        --summary benchmarks/results/small_objects_uniform.npz
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson interval of a fraction ``k / n``."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def material_gap(rho: np.ndarray, grasp, spec) -> np.ndarray:
    """``[B]`` mm: distance from the undeformed material (elements with density > 0, their
    centres) to the object's outline (a disc of ``spec.diameter``)."""
    nely, nelx = rho.shape[1:]
    h = grasp.width / nelx
    x = grasp.x0 + (np.arange(nelx) + 0.5) * h
    y = grasp.y0 + (np.arange(nely) + 0.5) * h
    gap = np.hypot(x[None, :] - spec.object_x, y[:, None] - spec.object_y) - 0.5 * spec.diameter
    return np.where(rho > 0, gap[None], np.inf).reshape(rho.shape[0], -1).min(1)


def sample(args) -> None:
    import jax
    import jax.numpy as jnp

    from pdns_jax.design.genotype import Population
    from pdns_jax.run import evaluator, initial_designs
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.runtime.parallel import use_cpu_devices
    from pdns_jax.tasks import make_task

    use_cpu_devices(args.cpu_devices)
    config = config_lib.load(args.config, args.set)
    config.scenario = [s for s in config.scenario if s.name in args.scenarios]
    if [s.name for s in config.scenario] != args.scenarios:
        raise SystemExit(f"--scenarios {args.scenarios}: the config has "
                         f"{[s.name for s in config.scenario]}")
    task = make_task(config)
    g = config.genotype
    init = f"hooks {g.hooks:g}, the rest {g.init}" if g.hooks else g.init
    evaluate = evaluator(task)
    rasterise = jax.jit(jax.vmap(lambda n, a: task.design(n, a)[1]))
    out = Path(args.out)
    done = dict(np.load(out)) if out.exists() else {}
    kept = start = int(done["nodes"].shape[0]) if done else 0
    draws = int(done["draws"]) if done else 0  # calls of the initialiser so far
    feasible_count = int(done["feasible"]) if done else 0
    t0 = time.perf_counter()
    while kept < args.n:
        nodes, alive = [], []
        while len(nodes) < args.batch:  # draw until a batch of simulated designs is full
            pop = initial_designs(jax.random.fold_in(jax.random.key(args.seed), draws), config,
                                  task, args.draw)
            draws += 1
            feasible = np.asarray(task.evaluation_cost(pop)) > 0
            feasible_count += int(feasible.sum())
            take = np.flatnonzero(feasible)[: args.batch - len(nodes)]  # the rest is dropped
            nodes += list(np.asarray(pop.nodes)[take])
            alive += list(np.asarray(pop.alive)[take])
        batch = Population(jnp.asarray(np.stack(nodes)), jnp.asarray(np.stack(alive)))
        ev = jax.block_until_ready(evaluate(batch))
        rho = np.asarray(rasterise(batch.nodes, batch.alive))
        rows = {"nodes": np.asarray(batch.nodes), "alive": np.asarray(batch.alive),
                "objectives": np.asarray(ev.objectives),
                "status": np.asarray(ev.extras["status"]), "volume": rho.mean((1, 2))}
        hist = ev.extras["histories"]
        rows["touched"] = np.stack([  # any force on the object at any row ([B, rows, 2])
            np.abs(np.asarray(hist[s.name]["contact_force"])).reshape(len(nodes), -1).max(1) > 0
            for s in task.scenarios], 1)
        rows["min_distance"] = np.stack([np.asarray(hist[s.name]["min_distance"]).min(1)
                                         for s in task.scenarios], 1)
        rows["material_gap"] = np.stack([material_gap(rho, config.grasp, spec)
                                         for spec in config.scenario], 1)
        done = {k: np.concatenate([done[k], v]) if k in done else v for k, v in rows.items()}
        kept = done["nodes"].shape[0]
        done.update(draws=np.asarray(draws), draw=np.asarray(args.draw),
                    feasible=np.asarray(feasible_count),
                    scenarios=np.asarray(args.scenarios), init=np.asarray(init),
                    config=np.asarray(json.dumps({"config": args.config, "set": args.set})))
        tmp = out.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **done)
        tmp.replace(out)
        spent = time.perf_counter() - t0
        print(f"{kept}/{args.n} designs simulated, {spent:.0f} s this call (compile "
              f"included), {spent / (kept - start):.2f} s per design", flush=True)
    summary(out)


def summary(path) -> None:
    """The fractions of the sample that touch and hold each object, with their intervals."""
    d = np.load(path)
    n = d["nodes"].shape[0]
    drawn = int(d["draws"]) * int(d["draw"])
    print(f"{path}: init {d['init']}, {n} designs simulated; of the {drawn} drawn, "
          f"{int(d['feasible']) / drawn:.1%} are linked and within the volume limit")
    for j, name in enumerate(d["scenarios"]):
        ok = d["status"][:, j] == 0
        touched = d["touched"][:, j] & ok
        held = (d["objectives"][:, j] < 0) & ok
        gap = d["material_gap"][:, j]
        for label, mask in (("touch", touched), ("hold", held)):
            lo, hi = wilson(int(mask.sum()), n)
            print(f"  {name}: {label} {int(mask.sum())} of {n} ({mask.mean():.1%}, 95 % "
                  f"{lo:.1%}-{hi:.1%})")
        print(f"  {name}: failed {int((~ok).sum())}; undeformed gap to the object (mm): "
              f"median {np.median(gap):.1f} over all, "
              f"{np.median(gap[touched]) if touched.any() else float('nan'):.1f} over the "
              f"designs that touch, largest gap that touched "
              f"{gap[touched].max() if touched.any() else float('nan'):.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", default="configs/grasp_4obj.toml")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--scenarios", nargs="+", default=["f3", "f4"])
    parser.add_argument("--n", type=int, default=1000, help="simulated designs to reach")
    parser.add_argument("--batch", type=int, default=50, help="designs per evaluation")
    parser.add_argument("--draw", type=int, default=256, help="designs drawn at a time")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cpu-devices", type=int, default=0)
    parser.add_argument("--out")
    parser.add_argument("--summary", help="print the summary of a sample and stop")
    args = parser.parse_args()
    if args.summary:
        summary(args.summary)
    else:
        if not args.out:
            parser.error("--out is required to sample")
        sample(args)


if __name__ == "__main__":
    main()
