"""Finite-strain accuracy versus wall time: Cook's membrane, the elastica, a 100 x 50 solve.

* ``cook``: compressible Neo-Hookean Cook's membrane (plane strain, mu = 0.4225 MPa,
  nu = 0.3, 1 N vertical dead load on the right edge, 1 mm thick): tip (48, 60) vertical
  displacement against the Q4 / 2x2-Gauss reference values of two independent codes
  (13.0694 / 13.5770 / 13.7214 mm at 8 / 16 / 32 elements per side) and the code gallery's
  converged 14.33 mm; compile and warm wall time, Newton iterations.
* ``elastica``: L/h = 50 plane-stress cantilever under a dead tip load, tip deflection against
  Bisshopp & Drucker (1945) at alpha = P L^2 / (E I) = 1, 2, 5, 10, over mesh refinement.
* ``solve``: one Newton solve of a 100 x 50 Q4 plane-strain cantilever (small and large
  deflection): warm time and iterations, and the per-iteration linear solve of the assembled
  tangent with the block Cholesky against scipy ``spsolve`` (SuperLU).

Usage::

    PYTHONPATH=. python benchmarks/hyper_accuracy.py --cook 8,16,32,64 \
        --elastica 100x2,200x4,400x8,800x16 --solve

OpenBLAS threads are pinned to 1 unless OPENBLAS_NUM_THREADS is set (small dense LAPACK
calls slow down badly with a thread pool on a shared machine).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spl  # noqa: E402

import fem_jax  # noqa: E402, F401
from fem_jax.hyperelastic import ElasticTerm  # noqa: E402
from fem_jax.materials import Material  # noqa: E402
from fem_jax.mesh import StructuredMesh  # noqa: E402
from fem_jax.newton import NewtonConfig, newton_solve  # noqa: E402
from fem_jax.potential import IncrementalPotential, LoadTerm  # noqa: E402
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet  # noqa: E402
from fem_jax.solvers import solve_spd  # noqa: E402

COOK_REF = {8: 13.0694, 16: 13.5770, 32: 13.7214}
COOK_GALLERY = 14.33
ELASTICA = {1.0: 0.30172, 2.0: 0.49346, 5.0: 0.71379, 10.0: 0.81061}


def _timed(fn, *args):
    """``(result, first-call seconds (compile + run), warm seconds)``."""
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    t1 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, t1 - t, time.perf_counter() - t1


def edge_load(mesh, total, edge="right"):
    """Consistent nodal forces ``[n_dofs]`` of a uniform vertical traction (total N)."""
    nodes = mesh.edge_nodes(edge)
    w = np.full(len(nodes), 1.0 / (len(nodes) - 1))
    w[[0, -1]] *= 0.5
    f = np.zeros(mesh.n_dofs)
    f[2 * nodes + 1] = total * w
    return f


def cook_mesh(n):
    """``n x n`` structured mapping of the trapezoid (0,0),(48,44),(48,60),(0,44) (mm)."""
    mesh = StructuredMesh(n, n)
    xi, eta = mesh.coords[:, 0], mesh.coords[:, 1]
    return mesh, np.stack([48.0 * xi, 44.0 * xi + eta * (44.0 - 28.0 * xi)], axis=1)


def bench_cook(sizes, n_steps, rtol):
    print(f"\n## Cook's membrane ({n_steps} load steps, Newton rtol {rtol:g})\n")
    print("| n x n | tip uy (mm) | reference | rel. diff | vs 14.33 | Newton its | "
          "compile+run (s) | warm (s) |")
    print("|---|---|---|---|---|---|---|---|")
    mu, nu = 0.4225, 0.3
    material = Material(E=2 * mu * (1 + nu), nu=nu, thickness=1.0)
    for n in sizes:
        mesh, coords = cook_mesh(n)
        tip = 2 * mesh.node_id(n, n) + 1
        dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")],
                                             np.zeros((n_steps, 1, 2)))
        scene = Scene(mesh, dirichlet, pad, 1, material, loads=True, coords=coords,
                      newton=NewtonConfig(rtol=rtol), record_dofs=np.array([tip]))
        loads = np.linspace(1, n_steps, n_steps)[:, None] / n_steps * edge_load(mesh, 1.0)[None]
        h, t_first, t_warm = _timed(jax.jit(make_simulator(scene)), jnp.ones(mesh.shape),
                                    jnp.asarray(path), jnp.asarray(loads))
        uy = float(h.u[tip])
        ref = COOK_REF.get(n)
        rel = f"{uy / ref - 1:+.1e}" if ref else "-"
        print(f"| {n} | {uy:.4f} | {ref if ref else '-'} | {rel} | "
              f"{uy / COOK_GALLERY - 1:+.2%} | {int(np.sum(h.iterations))} | "
              f"{t_first:.2f} | {t_warm:.3f} |", flush=True)


def bench_elastica(sizes, n_steps):
    print(f"\n## Elastica (L/h = 50, plane stress, nu = 0.3, {n_steps} load steps to "
          f"alpha = 10)\n")
    print("| mesh | err a=1 | err a=2 | err a=5 | err a=10 | Newton its | compile+run (s) | "
          "warm (s) |")
    print("|---|---|---|---|---|---|---|---|")
    L, hgt, E = 50.0, 1.0, 1.0
    alphas = np.array(sorted(ELASTICA))
    lam = np.unique(np.concatenate([np.linspace(0, 10, n_steps + 1)[1:], alphas]))
    for nx, ny in sizes:
        mesh = StructuredMesh(nx, ny, L, hgt)
        right = mesh.edge_nodes("right")
        f = edge_load(mesh, -E * hgt ** 3 / 12 / L ** 2)
        dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")],
                                             np.zeros((len(lam), 1, 2)))
        scene = Scene(mesh, dirichlet, pad, 1,
                      Material(E=E, nu=0.3, plane="stress", thickness=1.0), loads=True,
                      record_dofs=2 * right + 1, newton=NewtonConfig(max_iters=60))
        h, t_first, t_warm = _timed(jax.jit(make_simulator(scene)), jnp.ones(mesh.shape),
                                    jnp.asarray(path), jnp.asarray(lam[:, None] * f))
        v = -np.asarray(h.u_record).mean(axis=1) / L
        errs = [v[int(np.argmin(np.abs(lam - a)))] / ELASTICA[a] - 1 for a in alphas]
        print(f"| {nx}x{ny} | " + " | ".join(f"{e:+.2%}" for e in errs)
              + f" | {int(np.sum(h.iterations))} | {t_first:.2f} | {t_warm:.3f} |",
              flush=True)


def _assemble(mesh, ke, fixed):
    ed = mesh.element_dofs
    rows, cols = np.repeat(ed, 8, axis=1).ravel(), np.tile(ed, (1, 8)).ravel()
    k = sp.csr_matrix((np.asarray(ke).ravel(), (rows, cols)), shape=(mesh.n_dofs,) * 2)
    free = ~fixed
    return k[free][:, free].tocsc()


def bench_solve(repeats):
    print("\n## One Newton solve, 100 x 50 Q4 plane-strain cantilever (100 x 50 mm, E = 1 MPa,"
          " nu = 0.3)\n")
    print("| tip load (N) | tip uy (mm) | Newton its | compile+run (s) | warm (s) | "
          "block Cholesky / it (ms) | scipy spsolve / it (ms) |")
    print("|---|---|---|---|---|---|---|")
    mesh = StructuredMesh(100, 50, 100.0, 50.0)
    term = ElasticTerm.create(mesh, Material(E=1.0, nu=0.3, thickness=1.0))
    pot = IncrementalPotential((term, LoadTerm()))
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    rho = jnp.ones(mesh.shape)
    tip = 2 * mesh.node_id(100, 25) + 1

    @jax.jit
    def solve(f):
        data = {"densities": rho, "f_ext": f}
        return newton_solve(pot, mesh, solve_spd, data, jnp.zeros(mesh.n_dofs),
                            jnp.asarray(fixed), jnp.zeros(mesh.n_dofs),
                            force_scale=jnp.linalg.norm(f))

    lin = jax.jit(lambda ke, b: solve_spd(mesh, ke, jnp.asarray(fixed), b))
    for total in (-1e-3, -0.5):
        f = jnp.asarray(edge_load(mesh, total))
        r, t_first, t_warm = _timed(solve, f)
        ke = term.element_hessians(r.u, {"densities": rho})
        b = jnp.where(jnp.asarray(fixed), 0.0, f)
        jax.block_until_ready(lin(ke, b))
        t = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(lin(ke, b))
        t_lin = (time.perf_counter() - t) / repeats
        ka = _assemble(mesh, ke, fixed)
        bf = np.asarray(b)[~fixed]
        t = time.perf_counter()
        for _ in range(repeats):
            spl.spsolve(ka, bf)
        t_sp = (time.perf_counter() - t) / repeats
        print(f"| {total:g} | {float(r.u[tip]):.4f} | {int(r.iterations)} | {t_first:.2f} | "
              f"{t_warm:.3f} | {1e3 * t_lin:.1f} | {1e3 * t_sp:.1f} |", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cook", default="8,16,32", help="Cook mesh sizes n (n x n)")
    ap.add_argument("--cook-steps", type=int, default=2)
    ap.add_argument("--cook-rtol", type=float, default=1e-10)
    ap.add_argument("--elastica", default="100x2,200x4,400x8", help="meshes nx x ny")
    ap.add_argument("--elastica-steps", type=int, default=10)
    ap.add_argument("--solve", action="store_true", help="100 x 50 Newton solve timing")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"# hyper_accuracy  {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC"
          f"  {platform.processor() or platform.machine()}  {os.cpu_count()} cores  "
          f"load {load[0]:.1f}  jax {jax.__version__} {jax.default_backend()}")
    if args.cook:
        bench_cook([int(s) for s in args.cook.split(",")], args.cook_steps, args.cook_rtol)
    if args.elastica:
        sizes = [tuple(int(v) for v in s.split("x")) for s in args.elastica.split(",")]
        bench_elastica(sizes, args.elastica_steps)
    if args.solve:
        bench_solve(args.repeats)
    print(f"\nload at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
