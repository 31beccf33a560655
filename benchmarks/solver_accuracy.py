"""Accuracy of ``fem_jax.solvers.solve_spd`` on void-heavy designs, and what its status says.

For MBB half-beams with random pixel patterns (a fraction ``--void`` of the elements at
``E_min = 1e-9``, the rest solid) the compliance of our float64 solve, with 0, 1 and 2 steps of
iterative refinement, is compared with an extended-precision reference: the stiffness
assembled from the element matrices in NumPy's ``longdouble`` (80-bit on x86_64; a float64
assembly alone moves these compliances by 1e-3), solved by SuperLU's float64 factors refined
with ``longdouble`` residuals (to about 1e-7 in the compliance, printed). Printed per
design: compliance error, relative residual ``||b - A u|| / ||b||``, normwise backward error
``||b - A u|| / (|| |A| |u| || + ||b||)`` (what a backward-stable solver guarantees at about
``n eps``) with the assembled ``|A|`` and with the element bound ``sum_e |K_e|`` that
``solve_spd``'s status uses, and the status.

The references are assembled densely (scipy's sparse products have no longdouble path): about
2.5 GB of memory at 120x40, which bounds the sizes this runs at. Usage::

    PYTHONPATH=. python benchmarks/solver_accuracy.py --sizes 60x20,120x40 --designs 5
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import functools  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spl  # noqa: E402

import fem_jax  # noqa: E402, F401
from fem_jax import linear, problems, solvers  # noqa: E402


def reduced_matrix(problem, rho, dtype=np.float64):
    """Free-DOF stiffness (CSC, entries summed in ``dtype``), load and the free DOFs of
    ``problem`` at densities ``rho``."""
    mesh = problem.mesh
    ke = np.asarray(linear.element_matrices(problem, jnp.asarray(rho))).astype(dtype)
    ed = mesh.element_dofs
    dense = np.zeros((mesh.n_dofs, mesh.n_dofs), dtype)
    np.add.at(dense, (np.repeat(ed, 8, 1).ravel(), np.tile(ed, (1, 8)).ravel()), ke.ravel())
    dense[np.diag_indices(mesh.n_dofs)] += np.asarray(problem.springs, dtype)
    free = np.nonzero(~problem.fixed)[0]
    k = dense[np.ix_(free, free)]
    return (sp.csc_matrix(k) if dtype == np.float64 else k), problem.load[free], free


def reference_solution(k_long, f, steps: int = 10):
    """Extended-precision solution of ``k_long u = f`` (``k_long`` dense, assembled in
    longdouble; scipy's sparse products would round it to float64): float64 LU of its rounded
    copy, refined ``steps`` times with longdouble residuals. The residual reaches longdouble's
    own floor (about 1e-7 relative on these systems) within 2 steps; returns ``u`` and the
    spread of the compliance over the last 5 steps (relative), its uncertainty."""
    assert np.finfo(np.longdouble).eps < 1e-18, "needs an extended longdouble (x86_64)"
    lu = spl.splu(sp.csc_matrix(k_long.astype(np.float64)), permc_spec="MMD_AT_PLUS_A")
    fl = f.astype(np.longdouble)
    u = lu.solve(f).astype(np.longdouble)
    history = []
    for _ in range(steps):
        u = u + lu.solve(np.asarray(fl - k_long @ u, np.float64)).astype(np.longdouble)
        history.append(fl @ u)
    last = np.asarray(history[-5:], np.float64)
    return u, float(np.ptp(last) / abs(last.mean()))


def measures(k, f, u):
    """Relative residual and normwise backward error of ``u`` (float64 ``[n_free]``)."""
    r = f - k @ u
    ka = abs(k)
    return (np.linalg.norm(r) / np.linalg.norm(f),
            np.linalg.norm(r) / (np.linalg.norm(ka @ abs(u)) + np.linalg.norm(f)))


def _solve(problem, refine, rho):
    return solvers.solve_spd(problem.mesh, linear.element_matrices(problem, rho),
                             jnp.asarray(problem.fixed), jnp.asarray(problem.load),
                             jnp.asarray(problem.springs), refine=refine)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="60x20,120x40")
    parser.add_argument("--designs", type=int, default=5)
    parser.add_argument("--void", type=float, default=0.7)
    args = parser.parse_args(argv)
    print(f"{'mesh':>7} {'design':>6} {'refine':>6} {'compliance err':>14} {'rel residual':>12} "
          f"{'backward err':>12} {'(|K_e| bound)':>12} {'status':>6}")
    for size in args.sizes.split(","):
        nelx, nely = map(int, size.split("x"))
        problem = problems.mbb_beam(nelx, nely)
        rng = np.random.default_rng(0)
        solves = {r: jax.jit(functools.partial(_solve, problem, r)) for r in (0, 1, 2)}
        for d in range(args.designs):
            rho = np.where(rng.random(problem.mesh.shape) < args.void, 0.0, 1.0)
            k, f, free = reduced_matrix(problem, rho)
            u_ref, spread = reference_solution(reduced_matrix(problem, rho, np.longdouble)[0],
                                               f)
            c_ref = float(np.asarray(f, np.longdouble) @ u_ref)
            for r, solve in solves.items():
                u, status = solve(jnp.asarray(rho))
                uf = np.asarray(u)[free]
                res, bwd = measures(k, f, uf)
                ours = float(solvers.backward_error(problem.mesh, linear.element_matrices(
                    problem, jnp.asarray(rho)), problem.fixed, problem.load, u, problem.springs))
                err = abs(float(f @ uf) - c_ref) / abs(c_ref)
                print(f"{size:>7} {d:6d} {r:6d} {err:14.2e} {res:12.2e} {bwd:12.2e} "
                      f"{ours:12.2e} {int(status):6d}")
            print(f"{size:>7} {d:6d}    ref  C = {c_ref:.6e} (uncertainty {spread:.1e})",
                  flush=True)


if __name__ == "__main__":
    main()
