"""Exact SPD solves of the free DOFs only: LAPACK's banded Cholesky, called from ``jit``.

The system is the one of :func:`fem_jax.solvers.solve_spd`: ``K = sum_e P_e^T K_e P_e +
sum_p Q_p^T B_p Q_p + diag(springs)`` (element matrices, optional coupling blocks of contact
pairs), eliminated on the fixed DOFs. Only the free DOFs are factored: fixed DOFs, and with
them every node that :class:`~fem_jax.hyperelastic.ElasticTerm` eliminates because it touches
no material (a median 80 % of a random grasp design's DOFs), are dropped before the factor, so
the solve is exact for the eliminated system however much void a design holds.

Method, per call on the host (``jax.pure_callback``; ``vmap`` runs one call per design):

1. The free DOFs are numbered in a static band ordering (:class:`BandLayout`: DOFs sorted by
   their node's coordinate along the longer side of the body, then across it), compacted: the
   bandwidth of the compacted matrix is at most that of the whole mesh, and it shrinks with the
   void (a finger that fills half a column has half a column's bandwidth). With coupling
   blocks (contact between two bodies, self-contact), whose DOFs the static ordering can keep
   far apart, the compacted system is renumbered by reverse Cuthill-McKee.
2. The lower band of the compacted matrix is assembled with one ``bincount`` of the element
   (and pair) entries whose two DOFs are free.
3. LAPACK ``?pbtrf`` factors it, ``?pbtrs`` solves; one step of iterative refinement with
   the same factor (as the block solver does). A failed factor (``info > 0``) or a pivot below
   ``pivot_tol`` times its diagonal entry means not positive definite.

Why on the host: on the reference finger at 1 mm the whole solve takes 2.5-3.3 ms against
12.7-13.4 ms for the pure-JAX block Cholesky of ``fem_jax.solvers`` on the same system
(``docs/benchmarks.md``), and an ordering that skips the void needs shapes that change per
design, which a host call handles and a traced kernel does not. The block Cholesky stays the
path for accelerators (``method="block"``). No capacity can overflow: the host sizes the band
per call.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph

__all__ = ["BandLayout", "band_layout", "banded_solve"]


@dataclasses.dataclass(frozen=True, eq=False)
class BandLayout:
    """Static band ordering of a system's DOFs and the lower-triangle element entries.

    Attributes:
      n_dofs: DOFs of the system.
      order: int ``[n_dofs]``, ``order[k]`` = DOF at band position ``k``.
      rows, cols: int ``[n_entries]``, DOFs of each lower-triangle element entry (band
        position of ``rows`` >= that of ``cols``).
      entry: int ``[n_entries]``, flat index of that entry in ``element_matrices.reshape(-1)``.
      rank: int ``[n_dofs]``, band position of each DOF (inverse of ``order``).
    """

    n_dofs: int
    order: np.ndarray
    rank: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    entry: np.ndarray


def band_layout(element_dofs, dof_coords) -> BandLayout:
    """The band layout of elements ``element_dofs`` int ``[n_el, k]`` over DOFs whose nodes lie
    at ``dof_coords`` float ``[n_dofs, 2]`` (mm): DOFs sorted along the longer side of their
    bounding box, then across it, then by component."""
    edofs = np.asarray(element_dofs, np.int64)
    xy = np.asarray(dof_coords, np.float64)
    n = xy.shape[0]
    span = xy.max(axis=0) - xy.min(axis=0)
    major, minor = (0, 1) if span[0] >= span[1] else (1, 0)
    order = np.lexsort((np.arange(n), np.round(xy[:, minor], 9), np.round(xy[:, major], 9)))
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    k = edofs.shape[1]
    ri = np.broadcast_to(edofs[:, :, None], (edofs.shape[0], k, k))
    cj = np.broadcast_to(edofs[:, None, :], (edofs.shape[0], k, k))
    lower = (rank[ri] >= rank[cj]).reshape(-1)
    entry = np.flatnonzero(lower)
    return BandLayout(n, order, rank, ri.reshape(-1)[entry], cj.reshape(-1)[entry], entry)


@functools.lru_cache(maxsize=32)
def _lapack(dtype_char: str):
    probe = np.zeros((1, 1), dtype=np.dtype(dtype_char))
    return scipy.linalg.get_lapack_funcs(("pbtrf", "pbtrs"), (probe,))


def _host_solve(layout: BandLayout, refine: int, pivot_tol: float, ke, free, springs, b,
                pairs, pair_dofs):
    """NumPy side of :func:`banded_solve` for one system: returns ``(x [n_dofs], ok)``."""
    ke, b = np.asarray(ke), np.asarray(b)
    free = np.asarray(free) > 0.5
    x = b.copy()
    pos = np.full(layout.n_dofs, -1, np.int64)
    in_order = free[layout.order]
    nf = int(in_order.sum())
    if nf == 0:
        return x, np.True_
    pos[layout.order[in_order]] = np.arange(nf)

    rows, cols, vals = pos[layout.rows], pos[layout.cols], ke.reshape(-1)[layout.entry]
    coupled = False
    if pairs is not None and pairs.shape[0]:
        pd = np.asarray(pair_dofs, np.int64)
        pi = np.broadcast_to(pd[:, :, None], pairs.shape)
        pj = np.broadcast_to(pd[:, None, :], pairs.shape)
        pv = np.asarray(pairs)
        sel = (layout.rank[pi] >= layout.rank[pj]) & (pv != 0)
        coupled = bool(sel.any())
        rows = np.concatenate([rows, pos[pi[sel]]])
        cols = np.concatenate([cols, pos[pj[sel]]])
        vals = np.concatenate([vals, pv[sel]])
    keep = (rows >= 0) & (cols >= 0)
    rows, cols, vals = rows[keep], cols[keep], vals[keep]
    if coupled:
        # Contact couples DOFs the static ordering keeps apart (an object's element spans
        # several body columns): reverse Cuthill-McKee on this system's graph. On a soft
        # disc pressed by a finger at 1 mm it cuts the bandwidth from 228 to 87.
        graph = scipy.sparse.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(nf, nf))
        perm = scipy.sparse.csgraph.reverse_cuthill_mckee(graph.tocsr(), symmetric_mode=False)
        new = np.empty(nf, np.int64)
        new[perm] = np.arange(nf)
        fdofs = layout.order[in_order][perm]
        rows, cols = new[rows], new[cols]
        swap = rows < cols
        rows, cols = np.where(swap, cols, rows), np.where(swap, rows, cols)
    else:
        fdofs = layout.order[in_order]
    off = rows - cols
    kd = int(off.max()) if off.size else 0
    ab = np.bincount(off * nf + cols, weights=vals, minlength=(kd + 1) * nf)
    ab = ab.reshape(kd + 1, nf).astype(ke.dtype, copy=False)
    springs_f = np.asarray(springs)[fdofs]
    ab[0] += springs_f
    diag = ab[0].copy()

    pbtrf, pbtrs = _lapack(ab.dtype.char)
    factor, info = pbtrf(ab, lower=1, overwrite_ab=0)
    ok = info == 0 and bool(np.all(factor[0] ** 2 > pivot_tol * diag))
    if not ok:
        return np.zeros_like(x), np.False_

    strict = off > 0
    r_s, c_s, v_s = rows[strict], cols[strict], vals[strict]

    def matvec(v):  # lower-band entries, mirrored off the diagonal
        y = np.bincount(rows, weights=vals * v[cols], minlength=nf)
        y += np.bincount(c_s, weights=v_s * v[r_s], minlength=nf)
        return y + springs_f * v

    rhs = b[fdofs]
    sol, _ = pbtrs(factor, rhs, lower=1)
    for _ in range(refine):
        corr, _ = pbtrs(factor, rhs - matvec(sol), lower=1)
        sol = sol + corr
    x[fdofs] = sol
    return x, np.bool_(np.all(np.isfinite(sol)))


def banded_solve(layout: BandLayout, element_matrices, free, springs, b, *, pairs=None,
                 pair_dofs=None, refine: int = 1, pivot_tol: float = 1e-14):
    """Solve the eliminated system ``A x = b`` (``A = F K F + (I - F)``) on the host.

    Args:
      layout: the system's :class:`BandLayout` (static).
      element_matrices: ``[n_el, k, k]`` symmetric, in the DOF order of the layout's elements.
      free: float or bool ``[n_dofs]``, 1 on free DOFs.
      springs: ``[n_dofs]`` grounded springs on the diagonal of ``K``.
      b: ``[n_dofs]`` eliminated right-hand side (``x = b`` on fixed DOFs).
      pairs, pair_dofs: optional coupling blocks ``[P, m, m]`` and their DOFs int ``[P, m]``
        (entries that are exactly 0 are left out of the band).
      refine: steps of iterative refinement with the same factor.
      pivot_tol: a pivot below ``pivot_tol`` times its diagonal entry means not positive
        definite.

    Returns:
      ``(x [n_dofs], ok)``: ``ok`` False (and ``x`` zero) when the free block is not
      numerically positive definite. Jittable; under ``vmap`` one host call per design.
    """
    dtype = jnp.result_type(element_matrices, b)
    args = [jnp.asarray(element_matrices, dtype), jnp.asarray(free, dtype),
            jnp.asarray(springs, dtype), jnp.asarray(b, dtype)]
    with_pairs = pairs is not None
    if with_pairs:
        args += [jnp.asarray(pairs, dtype), jnp.asarray(pair_dofs, jnp.int32)]

    def host(ke, fr, sp, rhs, *rest):
        p, pd = (rest if with_pairs else (None, None))
        x, ok = _host_solve(layout, refine, pivot_tol, ke, fr, sp, rhs, p, pd)
        return x.astype(rhs.dtype), np.asarray(ok, np.bool_)

    shapes = (jax.ShapeDtypeStruct(args[3].shape, dtype), jax.ShapeDtypeStruct((), jnp.bool_))
    return jax.pure_callback(host, shapes, *args, vmap_method="sequential")
