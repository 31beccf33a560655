"""SIMP reference optima of the three structural problems, and the published checks.

1. Checks against published values (unit Q4, E_0 = 1, E_min = 1e-9, nu = 0.3, p = 3):
   top88 MBB 60x20, V* = 0.5, rmin 2.4: c = 216.81 (sensitivity filter), 233.71 (density
   filter) -- Andreassen et al. (2011); textbook force inverter 40x20, V* = 0.3, rmin 1.2,
   k_in = k_out = 0.1, sensitivity filter + OC: u_out = -1.117 -- Bendsoe & Sigmund (2003).
2. Reference optima at the paper's volume fractions (gripper 0.3, inverter 0.2, MBB 0.3), saved
   with their objectives to ``--out`` (npz: ``<name>_rho``, ``<name>_objective``,
   ``<name>_history``, ``<name>_settings``) for the comparison with graph-designed optima, and a
   figure of densities and deformed shapes; also each problem at the other volume fractions
   (``--other-volfracs``).

Usage::

    PYTHONPATH=. python benchmarks/simp_reference.py --out benchmarks/results/simp_optima.npz
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import fem_jax  # noqa: E402, F401
from fem_jax import linear, problems  # noqa: E402
from fem_jax.topopt import simp  # noqa: E402

CHECKS = [
    ("top88 MBB 60x20 V0.5 sensitivity", lambda: problems.mbb_beam(60, 20, volfrac=0.5),
     dict(rmin=2.4, filter="sensitivity"), 216.81),
    ("top88 MBB 60x20 V0.5 density", lambda: problems.mbb_beam(60, 20, volfrac=0.5),
     dict(rmin=2.4, filter="density"), 233.71),
    ("textbook inverter 40x20 V0.3", lambda: problems.force_inverter(40, 20, volfrac=0.3),
     dict(rmin=1.2, filter="sensitivity"), -1.117),
]

REFERENCES = [
    ("mbb_beam", lambda: problems.mbb_beam(60, 20, volfrac=0.3),
     dict(rmin=2.4, filter="density")),
    ("force_inverter", lambda: problems.force_inverter(40, 20, volfrac=0.2),
     dict(rmin=1.2, filter="sensitivity")),
    ("compliant_gripper", lambda: problems.compliant_gripper(80, 40, volfrac=0.3),
     dict(rmin=1.5, filter="sensitivity")),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="benchmarks/results/simp_optima.npz")
    ap.add_argument("--figure", default="benchmarks/results/simp_optima.png")
    ap.add_argument("--n-iter", type=int, default=1000)
    ap.add_argument("--skip-checks", action="store_true")
    ap.add_argument("--other-volfracs", default="0.2,0.3,0.5",
                    help="also optimise each problem at these V* (stored as <name>_v<V*>_...)")
    args = ap.parse_args(argv)
    print(f"# {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, "
          f"load {os.getloadavg()[0]:.1f}")
    if not args.skip_checks:
        print(f"{'check':<36} {'iters':>5} {'ours':>10} {'published':>10} {'rel. diff':>9}")
        for name, make, kw, ref in CHECKS:
            res = simp(make(), args.n_iter, **kw)
            ours = res.history[-1]  # objective of the last analysed design, as the codes print
            print(f"{name:<36} {res.n_iter:5d} {ours:10.4f} {ref:10.3f} "
                  f"{abs(ours - ref) / abs(ref):9.2e}", flush=True)

    store, results = {}, []
    print(f"{'reference optimum':<24} {'mesh':>7} {'V*':>4} {'iters':>5} {'conv':>5} "
          f"{'objective':>11} {'volume':>7} {'s':>6}")
    others = [float(v) for v in args.other_volfracs.split(",") if v]
    runs = [(name, make, kw, None) for name, make, kw in REFERENCES]
    for name, make, kw in REFERENCES:
        runs += [(f"{name}_v{v:g}", make, kw, v) for v in others if v != make().volfrac]
    for name, make, kw, vf in runs:
        p = make() if vf is None else make().replace(volfrac=vf)
        res = simp(p, args.n_iter, **kw)
        settings = dict(kw, volfrac=p.volfrac, nelx=p.mesh.nelx, nely=p.mesh.nely,
                        penal=p.material.penal, e_min=p.material.e_min, nu=p.material.nu)
        store[f"{name}_rho"] = res.rho
        store[f"{name}_objective"] = res.objective
        store[f"{name}_history"] = res.history
        store[f"{name}_settings"] = json.dumps(settings)
        if vf is None:
            results.append((p, res))
        print(f"{name:<24} {p.mesh.nelx:>3}x{p.mesh.nely:<3} {p.volfrac:4.2f} {res.n_iter:5d} "
              f"{str(res.converged):>5} {res.objective:11.5g} {res.rho.mean():7.3f} "
              f"{res.seconds:6.1f}", flush=True)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    np.savez_compressed(args.out, **store)
    print(f"saved {args.out}")

    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from fem_jax.plot import plot_deformed, plot_density

        fig, axes = plt.subplots(len(results), 2, figsize=(10, 2.6 * len(results)))
        for (p, res), row in zip(results, axes, strict=True):
            plot_density(p.mesh, res.rho, row[0], title=f"{p.name}: {res.objective:.4g}")
            u, _ = linear.solve(p, jnp.asarray(res.rho))
            plot_deformed(p.mesh, u, res.rho, ax=row[1])
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
        print(f"saved {args.figure}")


if __name__ == "__main__":
    main()
