"""Exact solver for symmetric positive-definite systems assembled on the structured mesh.

Contract of :func:`solve_spd` (one design; batch with ``jax.vmap``)::

    u, status = solve_spd(mesh, element_matrices, fixed_dofs, rhs, spring_diag=None)

* ``element_matrices`` float64 ``[n_elements, 8, 8]``: symmetric element matrices in the DOF order
  of ``mesh.element_dofs`` (only their lower block triangle is read). Global matrix
  ``K = sum_e P_e^T K_e P_e + diag(spring_diag)``.
* ``fixed_dofs`` bool ``[n_dofs]``: Dirichlet DOFs, eliminated exactly. **The solution there is
  the value of ``rhs`` at those DOFs** (prescribed displacements; pass zeros there for fixed
  supports). On free DOFs ``rhs`` is the load: ``(K u)_free = rhs_free``.
* ``spring_diag`` float64 ``[n_dofs]`` or ``None``: grounded springs added to the diagonal of K.
* Returns ``u`` float64 ``[n_dofs]`` and an int32 ``status`` (:class:`SolveStatus`): 0 = ok;
  1 = the matrix is not numerically positive definite on the free DOFs (a pivot is
  non-positive, non-finite or below ``pivot_tol`` times its diagonal entry: a zero-stiffness or
  floating part); 2 = the normwise backward error ``||r|| / (|| |A| |u| || + ||b||)`` of the
  eliminated system ``A u = b`` (``r = b - A u``; ``|A|`` assembled from the entrywise
  absolute values ``|K_e|``) exceeds ``rtol``: ``u`` is not the exact solution of any nearby
  system. A backward-stable float64 solve has a backward error of about 1e-16 however
  ill-conditioned the matrix (void-heavy designs at stiffness contrast 1e-9 included), where
  the plain relative residual ``||r|| / ||b||`` can be 1e-4: that is the conditioning, not a
  bad solve (``benchmarks/solver_accuracy.py``). ``u`` is all zeros when ``status == 1``
  and always finite; gradients are zero for failed solves.

Methods (``method=``): ``"banded"`` (the default on the CPU) hands the system to the host and
factors its free DOFs only with LAPACK's banded Cholesky (:mod:`fem_jax.banded`: the fixed DOFs,
and with them the void nodes Newton eliminates, are never factored); ``"block"`` (the default on
accelerators) is the pure-JAX block Cholesky below. Both give the same statuses and adjoint.

Block method: when DOFs are ordered strip by strip (node columns if ``nelx >= nely``, else node
rows), the assembled matrix is block tridiagonal with ``n_strips = max(nelx, nely) + 1``
diagonal blocks of size ``b = 2 (min(nelx, nely) + 1)``. A block Cholesky factorisation
(``lax.scan`` over the strips, dense Cholesky and triangular solves on ``b x b`` blocks) is
exact like a sparse direct solver, so it keeps its accuracy on void-heavy designs at stiffness
contrast 1e-9 where preconditioned iterative solvers stall, and it batches over designs with
``vmap`` on CPU and GPU. Cost per design: about ``5 b^3 n_strips`` flops, memory
``4 b^2 n_strips`` floats at peak (``2 b^2 n_strips`` kept for the adjoint). The choice
is measured against CHOLMOD and SuperLU in ``benchmarks/linear_throughput.py``.

Gradients: ``solve_spd`` has a custom VJP (adjoint method) that reuses the factorisation: with
``A lambda = g``, ``dL/dK_e = -(lambda_free)_e u_e^T``, ``dL/d spring_diag = -lambda_free * u``,
``dL/d rhs = lambda_free + fixed * (g - K lambda_free)``. The element-matrix cotangent is exact
for symmetric perturbations of ``K_e`` (e.g. ``K_e = E_e K_0``), the only kind a symmetric
problem has.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from fem_jax.banded import BandLayout, band_layout, banded_solve
from fem_jax.mesh import StructuredMesh

__all__ = ["SolveStatus", "solve_spd", "backward_error", "matvec", "block_layout", "SpdFactors",
           "spd_factor", "spd_apply", "mesh_band_layout"]


class SolveStatus(enum.IntEnum):
    """Result codes of :func:`solve_spd` (per design, never an exception)."""

    OK = 0
    NOT_POSITIVE_DEFINITE = 1
    INACCURATE = 2


@dataclasses.dataclass(frozen=True)
class BlockLayout:
    """Static index maps from mesh DOFs to the block-tridiagonal ordering.

    Attributes:
      n_blocks, block_size: number and size of the diagonal blocks.
      perm: int ``[n_dofs]``, ``perm[p]`` = mesh DOF at block position ``p = k * b + l``.
      pos: int ``[n_dofs]``, the inverse of ``perm`` (block position of each mesh DOF).
      scatter: int ``[n_elements * 64]``, flat target of each element-matrix entry ``(e, i, j)``
        in the buffer ``[D (n_blocks b b) | B ((n_blocks - 1) b b) | discard (1)]`` where ``D``
        holds the diagonal blocks and ``B[k] = A[block k + 1, block k]``; upper-triangle blocks
        go to the discard slot.
    """

    n_blocks: int
    block_size: int
    perm: np.ndarray
    pos: np.ndarray
    scatter: np.ndarray


@functools.lru_cache(maxsize=32)
def block_layout(mesh: StructuredMesh) -> BlockLayout:
    """Block-tridiagonal layout of ``mesh`` (strips along the longer side; cached)."""
    nx1, ny1 = mesh.nelx + 1, mesh.nely + 1
    iy, ix = np.divmod(np.arange(mesh.n_nodes), nx1)
    if mesh.nelx >= mesh.nely:  # strips are node columns
        nb, bsz, blk, loc = nx1, 2 * ny1, ix, iy
    else:  # strips are node rows
        nb, bsz, blk, loc = ny1, 2 * nx1, iy, ix
    pos = np.empty(mesh.n_dofs, dtype=np.int64)
    pos[0::2] = blk * bsz + 2 * loc
    pos[1::2] = blk * bsz + 2 * loc + 1
    perm = np.argsort(pos)

    epos = pos[mesh.element_dofs]  # [n_el, 8]
    k, l = np.divmod(epos, bsz)
    ki, kj = k[:, :, None], k[:, None, :]
    li, lj = l[:, :, None], l[:, None, :]
    n_d = nb * bsz * bsz
    diag_t = (ki * bsz + li) * bsz + lj
    off_t = n_d + (kj * bsz + li) * bsz + lj
    discard = n_d + (nb - 1) * bsz * bsz
    target = np.where(ki == kj, diag_t, np.where(ki == kj + 1, off_t, discard))
    return BlockLayout(
        nb, bsz, perm.astype(np.int32), pos.astype(np.int32), target.reshape(-1).astype(np.int32)
    )


def matvec(mesh: StructuredMesh, element_matrices, u, spring_diag=None):
    """``K u`` for the assembled matrix, matrix-free: float64 ``[n_dofs]``."""
    edofs = jnp.asarray(mesh.element_dofs)
    ke_u = jnp.einsum("eij,ej->ei", element_matrices, u[edofs])
    out = jnp.zeros(mesh.n_dofs, ke_u.dtype).at[edofs.reshape(-1)].add(ke_u.reshape(-1))
    return out if spring_diag is None else out + spring_diag * u


def _assemble_blocks(layout: BlockLayout, element_matrices, spring_diag, free_p):
    """Diagonal blocks ``D [nb, b, b]`` and sub-diagonal blocks ``B [nb-1, b, b]`` of the
    eliminated matrix ``F K F + (I - F)`` in block order (``free_p`` float ``[nb * b]``)."""
    nb, bsz = layout.n_blocks, layout.block_size
    size = nb * bsz * bsz + (nb - 1) * bsz * bsz + 1
    buf = jnp.zeros(size, element_matrices.dtype)
    buf = buf.at[jnp.asarray(layout.scatter)].add(element_matrices.reshape(-1))
    d = buf[: nb * bsz * bsz].reshape(nb, bsz, bsz)
    b = buf[nb * bsz * bsz : -1].reshape(nb - 1, bsz, bsz)
    fb = free_p.reshape(nb, bsz)
    eye = jnp.eye(bsz, dtype=d.dtype)
    d = d + eye * spring_diag.reshape(nb, bsz)[:, None, :]
    d = fb[:, :, None] * d * fb[:, None, :] + eye * (1.0 - fb)[:, None, :]
    b = fb[1:, :, None] * b * fb[:-1, None, :]
    return d, b


def _factor(d, b, pivot_tol):
    """Block Cholesky ``A = L L^T`` with ``L_kk`` lower and ``L_{k+1,k} = B_k L_kk^{-T}``.

    Returns the inverted diagonal factors ``Linv [nb, b, b]`` (``L_kk^{-1}``), the coupling
    blocks ``W [nb-1, b, b]`` (``W_k = L_kk^{-1} B_k^T``) and a positive-definiteness flag. Storing
    inverses makes the solves plain matrix-vector products (fast on CPU and GPU); the pivot test
    runs inside the scan (a reduction over the stacked factors afterwards is slow on XLA:CPU).
    """
    eye = jnp.eye(d.shape[-1], dtype=d.dtype)

    def chol_inv(s, d_k):
        lkk = jnp.linalg.cholesky(s)
        piv = jnp.diagonal(lkk) ** 2
        ok = jnp.all(piv > pivot_tol * jnp.diagonal(d_k))  # False on NaN
        return jsl.solve_triangular(lkk, eye, lower=True), ok

    def step(s, xs):
        d_k, d_next, b_k = xs
        linv, ok = chol_inv(s, d_k)
        w = linv @ b_k.T
        return d_next - w.T @ w, (linv, w, ok)

    s_last, (linvs, ws, oks) = jax.lax.scan(step, d[0], (d[:-1], d[1:], b))
    linv_last, ok_last = chol_inv(s_last, d[-1])
    linvs = jnp.concatenate([linvs, linv_last[None]], axis=0)
    return linvs, ws, jnp.all(oks) & ok_last


def _block_solve(linvs, ws, rhs_blocks):
    """Solve with the block factors: ``rhs_blocks [nb, b] -> x [nb, b]``."""

    # Forward: z_k = Linv_k (r_k - W_{k-1}^T z_{k-1}).
    def fwd_step(z_prev, xs):
        linv, w_prev, r = xs
        z = linv @ (r - w_prev.T @ z_prev)
        return z, z

    z0 = linvs[0] @ rhs_blocks[0]
    _, zs = jax.lax.scan(fwd_step, z0, (linvs[1:], ws, rhs_blocks[1:]))
    zs = jnp.concatenate([z0[None], zs], axis=0)

    # Backward: x_k = Linv_k^T (z_k - W_k x_{k+1}).
    def bwd_step(x_next, xs):
        linv, w, z = xs
        x = linv.T @ (z - w @ x_next)
        return x, x

    x_last = linvs[-1].T @ zs[-1]
    _, xs = jax.lax.scan(bwd_step, x_last, (linvs[:-1], ws, zs[:-1]), reverse=True)
    return jnp.concatenate([xs, x_last[None]], axis=0)


def _check(mesh, element_matrices, fixed_dofs, rhs, spring_diag):
    if not isinstance(mesh, StructuredMesh):
        raise ValueError(f"solve_spd: mesh must be a StructuredMesh, got {type(mesh).__name__}")
    n_el, n_dofs = mesh.n_elements, mesh.n_dofs
    if element_matrices.shape[-3:] != (n_el, 8, 8):
        raise ValueError(
            f"solve_spd: element_matrices must be [{n_el}, 8, 8], got {element_matrices.shape}"
        )
    for name, arr in (("fixed_dofs", fixed_dofs), ("rhs", rhs), ("spring_diag", spring_diag)):
        if arr is not None and arr.shape[-1:] != (n_dofs,):
            raise ValueError(f"solve_spd: {name} must be [{n_dofs}], got {arr.shape}")


def solve_spd(
    mesh: StructuredMesh,
    element_matrices,
    fixed_dofs,
    rhs,
    spring_diag=None,
    *,
    refine: int = 1,
    rtol: float = 1e-10,
    pivot_tol: float = 1e-14,
    method: str = "auto",
):
    """Solve ``K u = rhs`` on the free DOFs with ``u = rhs`` on ``fixed_dofs`` (see module doc).

    Args:
      mesh: the static mesh.
      element_matrices: float64 ``[n_elements, 8, 8]``, symmetric.
      fixed_dofs: bool ``[n_dofs]``, Dirichlet DOFs.
      rhs: float64 ``[n_dofs]``: loads on free DOFs, prescribed values on fixed DOFs.
      spring_diag: float64 ``[n_dofs]`` grounded spring stiffnesses, or ``None``.
      refine: steps of iterative refinement with the same factors (static). One step (the
        default) makes the compliance of void-heavy designs 14-230x more accurate; a second
        step gains nothing (``benchmarks/solver_accuracy.py``).
      rtol: normwise backward error above which ``status = INACCURATE``.
      pivot_tol: a pivot below ``pivot_tol`` times its diagonal entry means not positive definite.
      method: ``"banded"``: LAPACK's banded Cholesky of the free DOFs on the host
        (:mod:`fem_jax.banded`); ``"block"``: the pure-JAX block Cholesky of every DOF (the
        accelerator path); ``"auto"`` (default): banded when JAX's default backend is the
        CPU, block otherwise.

    Returns:
      ``(u, status)``: float64 ``[n_dofs]`` (finite), int32 scalar :class:`SolveStatus`.

    Example::

        u, status = jax.jit(lambda ke, f: solve_spd(mesh, ke, fixed, f))(ke, f)
    """
    element_matrices = jnp.asarray(element_matrices)
    fixed_dofs, rhs = jnp.asarray(fixed_dofs), jnp.asarray(rhs)
    _check(mesh, element_matrices, fixed_dofs, rhs, spring_diag)
    dtype = jnp.result_type(element_matrices.dtype, rhs.dtype)
    springs = jnp.zeros(mesh.n_dofs, dtype) if spring_diag is None else jnp.asarray(spring_diag)
    free = 1.0 - fixed_dofs.astype(dtype)
    return _solve(
        mesh, int(refine), float(rtol), float(pivot_tol), _method(method),
        element_matrices.astype(dtype), free, rhs.astype(dtype), springs.astype(dtype),
    )


def _method(method: str) -> str:
    if method not in ("auto", "banded", "block"):
        raise ValueError(f"solve_spd: method must be 'auto', 'banded' or 'block', got "
                         f"{method!r}")
    if method == "auto":
        return "banded" if jax.default_backend() == "cpu" else "block"
    return method


@functools.lru_cache(maxsize=32)
def mesh_band_layout(mesh: StructuredMesh) -> BandLayout:
    """The :class:`~fem_jax.banded.BandLayout` of ``mesh`` (node columns along its longer
    side, as the block layout's strips; cached)."""
    return band_layout(mesh.element_dofs, np.repeat(mesh.coords, 2, axis=0))


def _apply(mesh, ke, springs, free, x):
    """Eliminated operator ``A x = F K F x + (I - F) x``."""
    return free * matvec(mesh, ke, free * x, springs) + (1.0 - free) * x


def _inverse(layout, linvs, ws, v):
    """``A^{-1} v`` from the block factors, in mesh DOF order."""
    nb, bsz = layout.n_blocks, layout.block_size
    x = _block_solve(linvs, ws, v[jnp.asarray(layout.perm)].reshape(nb, bsz))
    return x.reshape(-1)[jnp.asarray(layout.pos)]


def _refined_solve(mesh, layout, linvs, ws, refine, ke, springs, free, v):
    x = _inverse(layout, linvs, ws, v)
    for _ in range(refine):
        x = x + _inverse(layout, linvs, ws, v - _apply(mesh, ke, springs, free, x))
    return x


class SpdFactors(NamedTuple):
    """Block Cholesky factors of the eliminated matrix of one design (:func:`spd_factor`)."""

    linvs: jax.Array
    ws: jax.Array
    ok: jax.Array


def spd_factor(mesh: StructuredMesh, element_matrices, free, spring_diag,
               pivot_tol: float = 1e-14) -> SpdFactors:
    """Factor ``F K F + (I - F)`` once (``free`` float ``[n_dofs]``, 1 on free DOFs) to apply
    its inverse many times with :func:`spd_apply` (e.g. as a preconditioner)."""
    layout = block_layout(mesh)
    perm = jnp.asarray(layout.perm)
    d, b = _assemble_blocks(layout, element_matrices, spring_diag[perm], free[perm])
    return SpdFactors(*_factor(d, b, pivot_tol))


def spd_apply(mesh: StructuredMesh, factors: SpdFactors, v):
    """``(F K F + (I - F))^{-1} v`` from :func:`spd_factor` ``[n_dofs]``."""
    return _inverse(block_layout(mesh), factors.linvs, factors.ws, v)


def _eliminated_rhs(mesh, ke, springs, free, rhs):
    fixed = 1.0 - free
    return free * (rhs - matvec(mesh, ke, fixed * rhs, springs)) + fixed * rhs


def _backward_error(mesh, ke, springs, free, b, u):
    res = jnp.linalg.norm(b - _apply(mesh, ke, springs, free, u))
    scale = jnp.linalg.norm(_apply(mesh, jnp.abs(ke), jnp.abs(springs), free, jnp.abs(u)))
    return res / jnp.maximum(scale + jnp.linalg.norm(b), jnp.finfo(u.dtype).tiny)


def backward_error(mesh: StructuredMesh, element_matrices, fixed_dofs, rhs, u,
                   spring_diag=None):
    """Normwise backward error of a solution ``u`` of the system of :func:`solve_spd` (same
    arguments): ``||b - A u|| / (|| |A| |u| || + ||b||)`` on the eliminated system ``A u = b``,
    a componentwise-weighted measure of how far ``A`` and ``b`` must change for ``u`` to be an
    exact solution (``|A|`` bounded by ``sum_e |K_e|``, so it reads up to 2x low). About 1e-16
    for a backward-stable float64 solve."""
    ke = jnp.asarray(element_matrices)
    free = 1.0 - jnp.asarray(fixed_dofs).astype(ke.dtype)
    springs = jnp.zeros(mesh.n_dofs, ke.dtype) if spring_diag is None else jnp.asarray(
        spring_diag, ke.dtype)
    b = _eliminated_rhs(mesh, ke, springs, free, jnp.asarray(rhs, ke.dtype))
    return _backward_error(mesh, ke, springs, free, b, jnp.asarray(u, ke.dtype))


def _forward(mesh, refine, rtol, pivot_tol, method, ke, free, rhs, springs):
    bvec = _eliminated_rhs(mesh, ke, springs, free, rhs)
    if method == "banded":
        u, ok = banded_solve(mesh_band_layout(mesh), ke, free, springs, bvec, refine=refine,
                             pivot_tol=pivot_tol)
        factors = ()
    else:
        layout = block_layout(mesh)
        perm = jnp.asarray(layout.perm)
        d, b = _assemble_blocks(layout, ke, springs[perm], free[perm])
        linvs, ws, ok = _factor(d, b, pivot_tol)
        u = _refined_solve(mesh, layout, linvs, ws, refine, ke, springs, free, bvec)
        factors = (linvs, ws)
    ok = ok & jnp.all(jnp.isfinite(u))
    backward = _backward_error(mesh, ke, springs, free, bvec, u)
    status = jnp.where(
        ok,
        jnp.where(backward <= rtol, SolveStatus.OK, SolveStatus.INACCURATE),
        SolveStatus.NOT_POSITIVE_DEFINITE,
    ).astype(jnp.int32)
    u = jnp.where(ok, u, 0.0)
    return (u, status), factors


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3, 4))
def _solve(mesh, refine, rtol, pivot_tol, method, ke, free, rhs, springs):
    return _forward(mesh, refine, rtol, pivot_tol, method, ke, free, rhs, springs)[0]


def _solve_fwd(mesh, refine, rtol, pivot_tol, method, ke, free, rhs, springs):
    (u, status), factors = _forward(mesh, refine, rtol, pivot_tol, method, ke, free, rhs,
                                    springs)
    return (u, status), (ke, free, springs, u, status, factors)


def _solve_bwd(mesh, refine, rtol, pivot_tol, method, saved, cotangents):
    ke, free, springs, u, status, factors = saved
    g = cotangents[0]
    if method == "banded":  # A is symmetric: the adjoint solve is a second host solve
        lam, _ = banded_solve(mesh_band_layout(mesh), ke, free, springs, free * g,
                              refine=refine, pivot_tol=pivot_tol)
    else:
        lam = _refined_solve(mesh, block_layout(mesh), *factors, refine, ke, springs, free, g)
    lam = jnp.where(status == SolveStatus.NOT_POSITIVE_DEFINITE, 0.0, lam)
    lf = free * lam
    edofs = jnp.asarray(mesh.element_dofs)
    d_ke = -lf[edofs][:, :, None] * u[edofs][:, None, :]
    d_springs = -lf * u
    d_rhs = lf + (1.0 - free) * (g - matvec(mesh, ke, lf, springs))
    return d_ke, jnp.zeros_like(free), d_rhs, d_springs


_solve.defvjp(_solve_fwd, _solve_bwd)
