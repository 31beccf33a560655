"""Two deformable bodies in one Newton solve: the DOF layout, body terms, the coupled solve.

The body of the design (on the structured background mesh) and a deformable object (on its own
mapped structured mesh) share one displacement vector ``u = [u_body (n1), u_object (n2)]``
(mm). Their elements are numbered body first, so element matrices are ``[n_el1 + n_el2, 8,
8]``; contact between the bodies adds 16 x 16 coupling blocks
(:class:`~fem_jax.potential.CoupledHessian`). Rigid obstacles that follow a prescribed motion
append their poses to ``u`` (:class:`WithPoses`): DOFs in no element, always held, coupled to
the body by contact blocks.

Linear solve (:func:`coupled_solve`), two methods:

* ``"banded"`` (the CPU default): one direct solve of the whole coupled system on the host,
  LAPACK's banded Cholesky of the free DOFs (:mod:`fem_jax.banded`): the DOFs of both bodies
  in one ordering by node position, renumbered by reverse Cuthill-McKee whenever a contact
  block is active, so the coupling stays inside a narrow band;
* ``"pcg"`` (accelerators): preconditioned conjugate gradients on the eliminated system,
  preconditioned by each body's own exact block-Cholesky factorisation (the element matrices of
  the body, contact diagonal blocks included). The preconditioned operator is the identity plus
  a term of the rank of the coupling, so CG converges in at most ``rank + 1`` iterations, in
  practice far fewer.

Either is exact to ``rtol`` (the normwise backward error of the direct solve, the relative
residual of PCG; 1e-10 by default) or reports ``INACCURATE``.
"""

from __future__ import annotations

import dataclasses
import functools
from functools import cached_property

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.banded import BandLayout, band_layout, banded_solve
from fem_jax.mesh import StructuredMesh
from fem_jax.potential import CoupledHessian
from fem_jax.solvers import SolveStatus, matvec, spd_apply, spd_factor

__all__ = ["TwoBodySystem", "WithPoses", "OnBody", "coupled_solve"]


@dataclasses.dataclass(frozen=True, eq=False)
class TwoBodySystem:
    """DOF and element layout of two bodies (static). Stands in for the mesh in Newton.

    ``other_coords``: ``[other.n_nodes, 2]`` positions of the other body's nodes (mm) when its
    mesh is mapped (default ``other.coords``); they place its DOFs in the band ordering.
    """

    body: StructuredMesh
    other: StructuredMesh
    other_coords: np.ndarray | None = None

    @property
    def n_dofs(self) -> int:
        return self.body.n_dofs + self.other.n_dofs

    @property
    def n_elements(self) -> int:
        return self.body.n_elements + self.other.n_elements

    @cached_property
    def element_dofs(self) -> np.ndarray:
        return np.concatenate([self.body.element_dofs,
                               self.other.element_dofs + self.body.n_dofs]).astype(np.int32)


@dataclasses.dataclass(frozen=True, eq=False)
class WithPoses:
    """A body's mesh or a :class:`TwoBodySystem`, then ``n_poses`` DOFs in no element (the
    poses ``(tx, ty, theta)`` of moving rigid obstacles, always held). Stands in for the mesh
    in Newton."""

    inner: object
    n_poses: int

    @property
    def n_dofs(self) -> int:
        return self.inner.n_dofs + self.n_poses

    @property
    def n_elements(self) -> int:
        return self.inner.n_elements

    @property
    def element_dofs(self) -> np.ndarray:
        return np.asarray(self.inner.element_dofs, np.int32)


@dataclasses.dataclass(frozen=True, eq=False)
class OnBody:
    """A one-body term acting on body ``block`` (0: the design's, 1: the object's) of a
    :class:`TwoBodySystem` or :class:`WithPoses` layout.

    The term sees its body's slice of ``u`` and ``data`` with the keys in ``rename`` mapped
    (e.g. ``{"densities": "object_densities"}``); its element Hessians are placed at its
    body's element rows.
    """

    term: object
    system: object
    block: int
    rename: tuple = ()

    def _slice(self, u):
        mesh, d0, _ = _blocks(self.system)[self.block]
        return u[d0: d0 + mesh.n_dofs]

    def _data(self, data):
        if not self.rename:
            return data
        out = dict(data)
        for mine, theirs in self.rename:
            out[mine] = data[theirs]
        return out

    def energy(self, u, data):
        return self.term.energy(self._slice(u), self._data(data))

    def element_hessians(self, u, data):
        ke = self.term.element_hessians(self._slice(u), self._data(data))
        mesh, d0, e0 = _blocks(self.system)[self.block]
        after = self.system.n_elements - e0 - mesh.n_elements

        def place(m):
            return jnp.concatenate([jnp.zeros((e0, 8, 8), m.dtype), m,
                                    jnp.zeros((after, 8, 8), m.dtype)])

        if isinstance(ke, CoupledHessian):  # a term coupling elements of this body
            return CoupledHessian(place(ke.elements), place(ke.contact), ke.pairs,
                                  ke.pair_dofs + d0, place(ke.contact_psd), ke.pairs_psd)
        return place(ke)

    def max_step(self, u, du, data):
        if not hasattr(self.term, "max_step"):
            return jnp.ones((), u.dtype)
        return self.term.max_step(self._slice(u), self._slice(du), self._data(data))


def _blocks(system):
    """``(mesh, dof offset, element offset)`` of each body of ``system`` (a
    :class:`TwoBodySystem`, one :class:`~fem_jax.mesh.StructuredMesh` whose contact couples
    its own elements, as self-contact does, or either inside :class:`WithPoses`)."""
    if isinstance(system, WithPoses):
        return _blocks(system.inner)
    if isinstance(system, TwoBodySystem):
        return ((system.body, 0, 0),
                (system.other, system.body.n_dofs, system.body.n_elements))
    return ((system, 0, 0),)


def _n_poses(system):
    return system.n_poses if isinstance(system, WithPoses) else 0


def _node_coords(system):
    """Positions (mm) of every body's nodes, in DOF-block order."""
    if isinstance(system, WithPoses):
        return _node_coords(system.inner)
    if isinstance(system, TwoBodySystem):
        other = system.other.coords if system.other_coords is None else system.other_coords
        return np.concatenate([system.body.coords, np.asarray(other, np.float64)])
    return np.asarray(system.coords, np.float64)


@functools.lru_cache(maxsize=32)
def system_band_layout(system) -> BandLayout:
    """Band layout of all DOFs of ``system`` by node position (poses last: always held)."""
    xy = np.repeat(_node_coords(system), 2, axis=0)
    poses = np.broadcast_to(xy.max(axis=0) + 1.0, (_n_poses(system), 2))
    return band_layout(np.asarray(system.element_dofs), np.concatenate([xy, poses]))


def _coupled_matvec(system, hess: CoupledHessian, springs, x):
    el = hess.elements + hess.contact
    y = jnp.concatenate([matvec(m, el[e0: e0 + m.n_elements], x[d0: d0 + m.n_dofs])
                         for m, d0, e0 in _blocks(system)]
                        + [jnp.zeros(_n_poses(system), x.dtype)])
    xp = x[hess.pair_dofs]  # [P, 16]
    y = y.at[hess.pair_dofs.reshape(-1)].add(jnp.einsum("pij,pj->pi", hess.pairs, xp).reshape(-1))
    return y + springs * x


def coupled_solve(system, hess: CoupledHessian, fixed, rhs, spring_diag, *,
                  rtol=1e-10, max_iters=400, method="auto"):
    """Solve ``K x = rhs`` on free DOFs, ``x = rhs`` on ``fixed`` (the contract of
    :func:`fem_jax.solvers.solve_spd`) for a :class:`CoupledHessian` (``system``: a
    :class:`TwoBodySystem`, or one body's :class:`~fem_jax.mesh.StructuredMesh` when only its
    own elements are coupled, either possibly inside :class:`WithPoses`, whose pose DOFs must be
    ``fixed``).

    ``method``: ``"banded"`` (direct, on the host), ``"pcg"`` (PCG preconditioned by each
    body's block Cholesky), ``"auto"`` (banded on the CPU backend, else pcg).

    Returns ``(x, status)``: ``NOT_POSITIVE_DEFINITE`` if a factorisation fails or CG meets a
    non-positive curvature; ``INACCURATE`` if the backward error (banded) or the relative
    residual after ``max_iters`` iterations (pcg) is above ``rtol``.
    """
    if method not in ("auto", "banded", "pcg"):
        raise ValueError(f"coupled_solve: method must be 'auto', 'banded' or 'pcg', got "
                         f"{method!r}")
    if method == "auto":
        method = "banded" if jax.default_backend() == "cpu" else "pcg"
    free = 1.0 - fixed.astype(rhs.dtype)
    el = hess.elements + hess.contact
    if method == "banded":
        return _banded_coupled(system, hess, el, free, rhs, spring_diag, rtol)
    blocks = _blocks(system)
    # The preconditioner only has to be SPD: each body's blocks with the coupling terms'
    # projected diagonal blocks (the exact ones, without their pairs, can be indefinite).
    pre = hess.elements + hess.contact_psd
    factors = [spd_factor(m, pre[e0: e0 + m.n_elements], free[d0: d0 + m.n_dofs],
                          spring_diag[d0: d0 + m.n_dofs]) for m, d0, e0 in blocks]

    def op(x):  # eliminated operator F K F + (I - F)
        return free * _coupled_matvec(system, hess, spring_diag, free * x) + (1.0 - free) * x

    def precond(r):
        return jnp.concatenate([spd_apply(m, f, r[d0: d0 + m.n_dofs])
                                for (m, d0, _), f in zip(blocks, factors, strict=True)]
                               + [r[r.shape[0] - _n_poses(system):]])

    fixed_f = 1.0 - free
    b = free * (rhs - _coupled_matvec(system, hess, spring_diag, fixed_f * rhs)) + fixed_f * rhs
    bnorm = jnp.maximum(jnp.linalg.norm(b), jnp.finfo(b.dtype).tiny)
    x0 = precond(b)
    r0 = b - op(x0)
    z0 = precond(r0)

    def cond(s):
        _, r, _, _, k, ok = s
        return (jnp.linalg.norm(r) > rtol * bnorm) & (k < max_iters) & ok

    def body(s):
        x, r, z, p, k, ok = s
        ap = op(p)
        rz = jnp.dot(r, z)
        pap = jnp.dot(p, ap)
        ok = ok & (pap > 0)
        alpha = rz / jnp.where(pap > 0, pap, 1.0)
        x = x + alpha * p
        r_new = r - alpha * ap
        z_new = precond(r_new)
        beta = jnp.dot(r_new, z_new) / jnp.where(rz != 0, rz, 1.0)
        return x, r_new, z_new, z_new + beta * p, k + 1, ok

    ok0 = jnp.all(jnp.stack([f.ok for f in factors]))
    x, r, _, _, _, ok = jax.lax.while_loop(cond, body, (x0, r0, z0, z0, 0, ok0))
    ok = ok & jnp.all(jnp.isfinite(x))
    accurate = jnp.linalg.norm(r) <= rtol * bnorm
    status = jnp.where(ok, jnp.where(accurate, SolveStatus.OK, SolveStatus.INACCURATE),
                       SolveStatus.NOT_POSITIVE_DEFINITE).astype(jnp.int32)
    return jnp.where(ok, x, 0.0), status


def _banded_coupled(system, hess, el, free, rhs, springs, rtol):
    """Direct solve of the coupled system by :func:`fem_jax.banded.banded_solve`."""
    fixed_f = 1.0 - free
    b = free * (rhs - _coupled_matvec(system, hess, springs, fixed_f * rhs)) + fixed_f * rhs
    x, ok = banded_solve(system_band_layout(system), el, free, springs, b, pairs=hess.pairs,
                         pair_dofs=hess.pair_dofs)
    ok = ok & jnp.all(jnp.isfinite(x))

    def op(h, s, v):
        return free * _coupled_matvec(system, h, s, free * v) + fixed_f * v

    res = jnp.linalg.norm(b - op(hess, springs, x))
    absolute = hess._replace(elements=jnp.abs(el), contact=jnp.zeros_like(el),
                             pairs=jnp.abs(hess.pairs))
    scale = jnp.linalg.norm(op(absolute, jnp.abs(springs), jnp.abs(x))) + jnp.linalg.norm(b)
    backward = res / jnp.maximum(scale, jnp.finfo(x.dtype).tiny)
    status = jnp.where(ok, jnp.where(backward <= rtol, SolveStatus.OK, SolveStatus.INACCURATE),
                       SolveStatus.NOT_POSITIVE_DEFINITE).astype(jnp.int32)
    return jnp.where(ok, x, 0.0), status
