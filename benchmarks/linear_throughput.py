"""Batched linear-FEM throughput: designs per second, solve + objective, float64.

Compares the exact block-tridiagonal Cholesky of ``fem_jax.solvers`` (jitted, batched with
``vmap``; compile time reported separately) with per-design sparse direct solves of the same
system, set up as a careful user would: the free-DOF matrix assembled straight into a fixed
CSC pattern (index maps built once, no per-design slicing), then SuperLU (``splu`` with the
symmetric ordering ``MMD_AT_PLUS_A``; scipy's default ``spsolve`` ordering, COLAMD, for
reference) and, when scikit-sparse is importable, CHOLMOD (fresh symbolic analysis per design,
and analysis reused across designs). Problem: the MBB half-beam (unit Q4, E_min = 1e-9, nu =
0.3, p = 3) with random densities in [0, 1]. Times are medians over ``--repeats`` runs (after
a warm-up run).

Usage::

    PYTHONPATH=. python benchmarks/linear_throughput.py --sizes 60x20,120x40,200x100 \
        --batches 1,16,64

OpenBLAS threads are pinned to 1 unless OPENBLAS_NUM_THREADS is set: on a shared, loaded
machine its thread pool makes small dense LAPACK calls (used by XLA:CPU for Cholesky) up to
100x slower. scikit-sparse is a benchmark-only dependency (add its folder to PYTHONPATH).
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
from fem_jax import linear, problems  # noqa: E402

try:
    from sksparse import cholmod  # noqa: E402
except ImportError:  # benchmark-only dependency
    cholmod = None


def _designs(problem, n, seed=0):
    return np.random.default_rng(seed).random((n, *problem.mesh.shape))


def _time(fn, repeats):
    """Median wall time of ``repeats`` calls after one warm-up call."""
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def bench_jax(problem, batch, repeats, chunk):
    """``chunk`` designs per vmap (lax.map over the chunks); chunk 1 = one design at a time."""
    rhos = jnp.asarray(_designs(problem, batch))
    fn = jax.jit(lambda rs: linear.objective_batch(problem, rs, batch_size=min(chunk, batch)))
    t = time.perf_counter()
    fn = fn.lower(rhos).compile()  # ahead of time: compile separately from the runs
    compile_s = time.perf_counter() - t
    run = _time(lambda: fn(rhos).block_until_ready(), repeats)
    return compile_s, run


class _Assembler:
    """The free-DOF stiffness of ``problem`` in CSC form: the pattern and the map from element
    entries to its nonzeros are built once; a design only scales and sums the entries."""

    def __init__(self, problem):
        mesh = problem.mesh
        ed = mesh.element_dofs
        rows, cols = np.repeat(ed, 8, 1).ravel(), np.tile(ed, (1, 8)).ravel()
        index = np.full(mesh.n_dofs, -1)
        free = np.nonzero(~problem.fixed)[0]
        index[free] = np.arange(free.size)
        r, c = index[rows], index[cols]
        keep = (r >= 0) & (c >= 0)
        pattern = sp.csc_matrix((np.arange(1, keep.sum() + 1, dtype=float), (r[keep], c[keep])),
                                shape=(free.size, free.size))
        pattern.sum_duplicates()
        # The nonzero each kept element entry adds to: a COO->CSC map through a dense key.
        key = c[keep] * free.size + r[keep]
        csc_rows = pattern.indices
        csc_cols = np.repeat(np.arange(free.size), np.diff(pattern.indptr))
        order = np.argsort(csc_cols * free.size + csc_rows)
        self.slot = order[np.searchsorted((csc_cols * free.size + csc_rows)[order], key)]
        self.keep = keep
        self.pattern = pattern
        self.ke0 = linear.q4_stiffness(mesh.hx, mesh.hy, problem.material.nu).ravel()
        self.spring = np.asarray(problem.springs)[free]
        self.diag = np.nonzero(csc_rows == csc_cols)[0]  # column order: the diagonal j, j
        self.f = problem.load[free]
        self.mat = problem.material

    def __call__(self, rho):
        e = self.mat.e_min + rho.reshape(-1) ** self.mat.penal * (self.mat.e0 - self.mat.e_min)
        vals = (e[:, None] * self.ke0[None]).ravel()[self.keep]
        data = np.bincount(self.slot, weights=vals, minlength=self.pattern.nnz)
        data[self.diag] += self.spring
        return sp.csc_matrix((data, self.pattern.indices, self.pattern.indptr),
                             shape=self.pattern.shape)


def bench_scipy(problem, n_designs, repeats, permc_spec):
    asm = _Assembler(problem)
    rhos = _designs(problem, n_designs)

    def run():
        for r in rhos:
            u = spl.splu(asm(r), permc_spec=permc_spec).solve(asm.f)
            float(asm.f @ u)

    return _time(run, repeats) / n_designs


def bench_cholmod(problem, n_designs, repeats, reuse):
    asm = _Assembler(problem)
    rhos = _designs(problem, n_designs)
    sym = cholmod.analyze(asm(rhos[0])) if reuse else None

    def run():
        for r in rhos:
            k = asm(r)
            if reuse:
                factor = sym.cholesky(k)
            else:
                factor = cholmod.cholesky(k)
            float(asm.f @ factor(asm.f))

    return _time(run, repeats) / n_designs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="60x20,120x40,200x100")
    ap.add_argument("--batches", default="1,16,64")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunks", default="1,16", help="designs per vmap chunk (1: lax.map)")
    ap.add_argument("--reference-designs", type=int, default=5)
    args = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    batches = [int(b) for b in args.batches.split(",")]

    print(f"# {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"load {os.getloadavg()[0]:.1f}, jax {jax.__version__} on {jax.devices()[0].platform},"
          f" OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    hdr = f"{'mesh':>8} {'free dofs':>9} {'method':<26} {'batch':>5} {'compile s':>9} " \
          f"{'ms/batch':>10} {'designs/s':>10}"
    print(hdr)
    print("-" * len(hdr))
    for nelx, nely in sizes:
        p = problems.mbb_beam(nelx, nely, volfrac=0.5)
        nfree = int((~p.fixed).sum())
        tag = f"{nelx}x{nely}"
        for b in batches:
            for chunk in sorted({min(int(c), b) for c in args.chunks.split(",")}):
                c, t = bench_jax(p, b, args.repeats, chunk)
                name = f"jax block Chol. vmap {chunk}"
                print(f"{tag:>8} {nfree:9d} {name:<26} {b:5d} {c:9.2f} "
                      f"{1e3 * t:10.2f} {b / t:10.1f}", flush=True)
        nref = args.reference_designs
        for spec in ("MMD_AT_PLUS_A", "COLAMD"):
            t = bench_scipy(p, nref, args.repeats, spec)
            name = f"SuperLU {spec}"
            print(f"{tag:>8} {nfree:9d} {name:<26} {1:5d} {'-':>9} "
                  f"{1e3 * t:10.2f} {1 / t:10.1f}", flush=True)
        if cholmod is not None:
            for reuse in (False, True):
                t = bench_cholmod(p, nref, args.repeats, reuse)
                name = "CHOLMOD (analysis reused)" if reuse else "CHOLMOD"
                print(f"{tag:>8} {nfree:9d} {name:<26} {1:5d} {'-':>9} {1e3 * t:10.2f} "
                      f"{1 / t:10.1f}", flush=True)


if __name__ == "__main__":
    main()
