"""Is the large rigid disc's contact zone resolved by the mesh? Scenario f1 of saved designs on
several meshes: the force on the disc, the pull force and the counted contact length, beside
the Hertz width that force would give (plane strain, one patch, a rigid cylinder of the disc's
radius on a half-space of the finger's material: ``2a = 2 sqrt(4 P' R / (pi E*))``, ``P'`` the
normal force per mm of depth). The simulator's contact length converges slowly with the
elements across a zone (``docs/contact.md``, Hertz table: +29 % at three per half-width, +5 %
at twelve); a zone one or two elements wide is counted in whole segments.

    PYTHONPATH=. python benchmarks/contact_resolution.py --select 0,21,26 --nelx 50,100,200 \\
        --out benchmarks/results/contact_resolution.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from grasp_speed import simulated_densities  # noqa: E402  (benchmarks/)

from pdns_jax.runtime import config as config_lib  # noqa: E402
from pdns_jax.tasks import make_task  # noqa: E402
from pdns_jax.tasks.grasp import _trapezoid, scenario_outputs  # noqa: E402


def hertz_width(force, depth, radius, e, nu):
    """Contact width ``2a`` (mm) of a rigid cylinder pressed by ``force`` (N) over ``depth``."""
    e_star = e / (1 - nu**2)
    return 2 * np.sqrt(4 * force / depth * radius / (np.pi * e_star))


def simulate(config_path, nelx, designs, ids, scenario_name, extra):
    """Per design: f1, the stroke's rows (s, contact force, length, pull force)."""
    nely = round(nelx * 26 / 50)
    config = config_lib.load(config_path, [f"task.nelx={nelx}", f"task.nely={nely}", *extra])
    task = make_task(config)
    saved = np.load(designs)
    rho = simulated_densities(task, saved["nodes"][ids], saved["alive"][ids])
    (sc,) = [s for s in task.scenarios if s.name == scenario_name]
    run = jax.jit(lambda r: scenario_outputs(sc, sc.simulate(r, jnp.asarray(sc.path))))
    out = []
    for k, i in enumerate(ids):
        value, status, hist = run(rho[k])
        s = np.asarray(sc.pull_stroke(hist["t"]))
        force = np.linalg.norm(np.asarray(hist["contact_force"]), axis=-1)
        out.append({"id": int(i), "value": float(value), "status": int(status), "s": s.tolist(),
                    "force": force.tolist(),
                    "length": (np.asarray(hist["contact_area"]) / config.grasp.thickness).tolist(),
                    "pull_work": float(_trapezoid(hist["pull_force"], jnp.asarray(s))),
                    "force_integral": float(_trapezoid(jnp.asarray(force), jnp.asarray(s)))})
        print(f"nelx {nelx} design {i}: f1 {float(value):.1f} status {int(status)}", flush=True)
    return out, sc.spec, config.grasp


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/grasp_small.toml")
    ap.add_argument("--designs", default="benchmarks/data/grasp_accuracy.npz")
    ap.add_argument("--select", default="0,21,26")
    ap.add_argument("--nelx", default="50,100,200")
    ap.add_argument("--scenario", default="f1")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", default="benchmarks/results/contact_resolution.json")
    args = ap.parse_args()
    ids = [int(v) for v in args.select.split(",")]
    results = {}
    for nelx in (int(v) for v in args.nelx.split(",")):
        rows, spec, setup = simulate(args.config, nelx, args.designs, ids, args.scenario,
                                     args.set)
        results[str(nelx)] = rows
    with open(args.out, "w") as fh:
        json.dump({"config": args.config, "set": args.set, "results": results}, fh)
    print("\n| design | h (mm) | f1 (mm^3) | force at closure (N) | Hertz 2a (mm) | counted "
          "length (mm) | mean length over the pull (mm) | int force ds (N mm) | pull work (N mm) |")
    print("|---" * 9 + "|")
    for i in ids:
        for nelx, rows in results.items():
            r = next(r for r in rows if r["id"] == i)
            s, force, length = (np.asarray(r[k]) for k in ("s", "force", "length"))
            closed = np.flatnonzero(s == 0)[-1]
            width = hertz_width(force[closed], setup.thickness, spec.diameter / 2, setup.E,
                                setup.nu)
            pulled = s > 0
            print(f"| {i} | {setup.width / int(nelx):g} | {r['value']:.1f} | {force[closed]:.3f} "
                  f"| {width:.2f} | {length[closed]:.2f} | {np.mean(length[pulled]):.2f} | "
                  f"{r['force_integral']:.3f} | {r['pull_work']:.3f} |")


if __name__ == "__main__":
    main()
