"""Newton's method on an incremental potential, one design per call, batched with ``vmap``.

Each iteration, at displacement ``u`` (mm):

1. ``g = grad E(u)``; ``K`` = the terms' element Hessians, assembled by the linear solver,
   plus a relative diagonal shift ``regularization * diag(K)``. The exact tangent gives
   quadratic convergence; where it is not positive definite (buckling, compression) or gives no
   descent direction, the iteration uses the element-wise projected (positive semi-definite)
   tangent instead, as IPC does, so that every step descends.
2. Solve ``K d = -g`` on the free DOFs with ``d = u_target - u`` on the fixed ones (Dirichlet
   DOFs and eliminated void nodes): while prescribed values are not yet reached, the step is a
   *predictor* that moves the boundary and the linearised response together.
3. Step filter: ``alpha_max = E.max_step(u, d)`` (no solid element inverts: ``J > 0``).
4. Line search on ``E`` from ``alpha_max``: the full step is taken if it satisfies Armijo, or
   if ``E`` rose by at most ``sqrt(eps) |E|`` while the free gradient norm fell (close to the
   solution the energy change of a Newton step is below the round-off of the energy, whose
   O(1) terms cancel to O(strain^2), while the gradient is still accurate); otherwise
   backtracking by halving until Armijo holds. Each trial evaluates the energy and its
   gradient (one copy of the gradient in the program); the accepted trial's gradient is
   the next iterate's and the result's. Predictor steps take ``alpha_max``.
5. Converged when prescribed values are reached and
   ``||g_free|| <= rtol * (||g_fixed|| + force_scale) + atol`` (the reactions ``g_fixed`` and
   the applied load set the force scale of the problem).

Results are per design (:class:`NewtonStatus`); ``lax.while_loop`` with masked updates means a
failed design stops updating while the others go on, and nothing non-finite leaves the kernel.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from fem_jax.hyperelastic import project_psd
from fem_jax.potential import CoupledHessian

__all__ = ["NewtonStatus", "NewtonConfig", "NewtonResult", "newton_solve"]


class NewtonStatus(enum.IntEnum):
    """Per-design result of :func:`newton_solve`."""

    CONVERGED = 0
    BUDGET_EXHAUSTED = 1
    LINE_SEARCH_FAILED = 2
    INVALID_INPUT = 3
    LINEAR_SOLVE_FAILED = 4
    #: Set by the simulator, not by Newton: the start configuration touches or penetrates an
    #: obstacle (``ContactHistory`` names the pair and its distance); nothing is simulated.
    START_INTERSECTING = 5
    #: Set by the simulator: the contact boundary has more segments than its capacity, or a
    #: step ended with more active body-object pairs than ``pair_capacity``.
    CAPACITY_EXCEEDED = 6
    #: Set by a caller that rules a design out before simulating it (a task whose constraint
    #: the decoded design already violates): nothing was simulated.
    NOT_SIMULATED = 7


@dataclasses.dataclass(frozen=True)
class NewtonConfig:
    """Static options of :func:`newton_solve`.

    Attributes:
      max_iters: iteration budget per solve.
      rtol, atol: convergence tolerance on the free-DOF gradient (relative; absolute in N).
      armijo: sufficient-decrease constant of the line search.
      max_halvings: line-search budget; failing it gives ``LINE_SEARCH_FAILED``.
      regularization: relative diagonal shift added to the assembled tangent.
      hessian: ``"exact"``: the exact tangent, replaced by the projected (element-wise positive
        semi-definite) one in iterations where the exact one is not positive definite or gives
        no descent direction; ``"projected"``: always the projected tangent (IPC's choice).
    """

    max_iters: int = 50
    rtol: float = 1e-8
    atol: float = 1e-12
    armijo: float = 1e-4
    max_halvings: int = 40
    regularization: float = 1e-12
    hessian: str = "exact"

    def __post_init__(self):
        if self.max_iters < 1 or self.max_halvings < 1:
            raise ValueError(f"NewtonConfig: max_iters and max_halvings must be >= 1, got "
                             f"{self.max_iters}, {self.max_halvings}")
        if not (self.rtol >= 0 and self.atol >= 0 and self.rtol + self.atol > 0):
            raise ValueError(f"NewtonConfig: need rtol, atol >= 0 and not both 0, got "
                             f"{self.rtol}, {self.atol}")
        if self.hessian not in ("exact", "projected"):
            raise ValueError(f"NewtonConfig: hessian must be 'exact' or 'projected', got "
                             f"{self.hessian!r}")
        if not (0 < self.armijo < 0.5 and self.regularization >= 0):
            raise ValueError(f"NewtonConfig: need 0 < armijo < 0.5, regularization >= 0, got "
                             f"{self.armijo}, {self.regularization}")


class NewtonResult(NamedTuple):
    """Outcome of one solve (batched leading axis under ``vmap``).

    Attributes:
      u: displacement ``[n_dofs]`` (mm): the last accepted iterate (finite).
      status: int32 :class:`NewtonStatus`.
      iterations: Newton iterations taken (int32).
      halvings: line-search halvings summed over iterations (int32).
      projected: iterations that used the projected tangent (int32).
      grad_norm: ``||g_free||`` at ``u`` (N).
      energy: ``E(u)`` (N mm).
      gradient: ``dE/du`` at ``u`` ``[n_dofs]`` (N; on the fixed DOFs, their reactions).
    """

    u: jax.Array
    status: jax.Array
    iterations: jax.Array
    halvings: jax.Array
    projected: jax.Array
    grad_norm: jax.Array
    energy: jax.Array
    gradient: jax.Array


class _State(NamedTuple):
    u: jax.Array
    e: jax.Array
    g: jax.Array
    it: jax.Array
    halvings: jax.Array
    projected: jax.Array
    status: jax.Array
    done: jax.Array


def _all_finite(tree):
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def _project(ke, project):
    """Element-wise PSD projection where ``project`` (a :class:`CoupledHessian`'s coupling
    blocks: their per-pair projections)."""
    if isinstance(ke, CoupledHessian):
        ke = ke.projected(project)
        return ke._replace(elements=lax.cond(project, project_psd, lambda m: m, ke.elements))
    return lax.cond(project, project_psd, lambda m: m, ke)


def _diagonal(ke, edofs, u):
    """Diagonal of the assembled matrix ``[n_dofs]``."""
    if isinstance(ke, CoupledHessian):
        el = ke.elements + ke.contact
        return jnp.zeros_like(u).at[edofs.reshape(-1)].add(
            jnp.diagonal(el, axis1=1, axis2=2).reshape(-1))
    return jnp.zeros_like(u).at[edofs.reshape(-1)].add(
        jnp.diagonal(ke, axis1=1, axis2=2).reshape(-1))


def newton_solve(potential, mesh, linear_solve, data, u0, fixed, u_target,
                 config: NewtonConfig = NewtonConfig(), force_scale=0.0, skip=False,
                 reaction_dofs=None, max_iters=None):
    """Minimise ``potential.energy(u, data)`` with ``u = u_target`` on ``fixed`` DOFs.

    Args:
      potential: an :class:`~fem_jax.potential.IncrementalPotential` (static).
      mesh: the :class:`~fem_jax.mesh.StructuredMesh` the element Hessians live on.
      linear_solve: ``(mesh, element_matrices, fixed, rhs, spring_diag) -> (x, status)`` with
        ``x = rhs`` on fixed DOFs and ``(K x)_free = rhs_free``; status 0 = ok (the contract
        of :func:`fem_jax.solvers.solve_spd`).
      data: per-design pytree read by the terms.
      u0: starting displacement ``[n_dofs]`` (mm); its element must not be inverted.
      fixed: bool ``[n_dofs]``, DOFs held at ``u_target``.
      u_target: ``[n_dofs]`` prescribed values (read on fixed DOFs only).
      config: static options.
      force_scale: characteristic force (N), e.g. ``||f_ext||``, in the convergence test.
      reaction_dofs: bool ``[n_dofs]``, the fixed DOFs whose gradient is a reaction force (N)
        in the convergence test (default: all fixed DOFs; a held rotation, whose gradient is a
        moment, is left out).
      skip: bool; if true the solve is not attempted (returns ``u0`` with ``INVALID_INPUT``):
        lets a time stepper stop a design that failed earlier without leaving the batch.
      max_iters: optional (traced) int, a smaller budget than ``config.max_iters`` for this
        solve (adaptive stepping cuts a substep that needs more).

    Returns:
      :class:`NewtonResult`.
    """
    dtype = u0.dtype
    eps = jnp.finfo(dtype).eps
    free = ~fixed
    u_target = jnp.where(fixed, u_target, 0.0).astype(dtype)

    reacting = fixed if reaction_dofs is None else fixed & reaction_dofs
    budget = (config.max_iters if max_iters is None
              else jnp.minimum(jnp.asarray(max_iters, jnp.int32), config.max_iters))

    def residual_norms(g):
        return (jnp.linalg.norm(jnp.where(free, g, 0.0)),
                jnp.linalg.norm(jnp.where(reacting, g, 0.0)))

    def converged(u, g, slack=1.0):
        gf, gd = residual_norms(g)
        reached = jnp.all(jnp.where(fixed, u == u_target, True))
        return reached & (gf <= slack * (config.rtol * (gd + force_scale) + config.atol))

    valid = _all_finite((data, u0, u_target, force_scale)) & ~jnp.asarray(skip)
    u_start = jnp.where(valid, u0, 0.0)
    e0, g0 = potential.value_and_gradient(u_start, data)
    valid = valid & jnp.isfinite(e0) & jnp.all(jnp.isfinite(g0))
    g0 = jnp.where(valid, g0, 0.0)
    e_start = jnp.where(valid, e0, 0.0)
    done0 = ~valid | converged(u_start, g0)
    state = _State(
        u=u_start, e=jnp.where(valid, e0, 0.0), g=g0, it=jnp.zeros((), jnp.int32),
        halvings=jnp.zeros((), jnp.int32), projected=jnp.zeros((), jnp.int32),
        status=jnp.where(valid, NewtonStatus.CONVERGED, NewtonStatus.INVALID_INPUT).astype(
            jnp.int32
        ),
        done=done0,
    )

    def line_search(u, e, g, d, alpha0, predictor):
        """Step ``u -> u + alpha d``: returns ``(u_new, e_new, g_new, halvings, ok)``.

        The first trial ``alpha0`` is accepted if it satisfies Armijo, or (round-off regime)
        if ``E`` rose by at most ``sqrt(eps) |E|`` while the free gradient norm fell; a
        predictor step is accepted if ``E`` is finite. Otherwise backtrack (Armijo, halving).
        """
        slope = jnp.dot(g, d)
        slack = 1e3 * eps * jnp.abs(e)

        def take(alpha):
            return jnp.where(fixed & (alpha >= 1.0), u_target, u + alpha * d)

        def armijo(alpha, e_new):
            return e_new <= e + config.armijo * alpha * slope + slack  # False for NaN

        g_norm = residual_norms(g)[0]

        def cond(c):
            alpha, j, e_new, _, full_ok = c
            return (j == 0) | (~armijo(alpha, e_new) & (j <= config.max_halvings) & ~full_ok
                               & ~predictor)

        def trial(c):
            # One evaluation per trial, the gradient included: the program holds one copy of
            # the energy's gradient for the whole line search (compile time), and the
            # accepted trial's gradient is the next iterate's.
            alpha, j, _, _, full_ok = c
            alpha = jnp.where(j == 0, alpha0, 0.5 * alpha)
            e_a, g_a = potential.value_and_gradient(take(alpha), data)
            finite = jnp.isfinite(e_a) & jnp.all(jnp.isfinite(g_a))
            noise_ok = (e_a <= e + jnp.sqrt(eps) * jnp.abs(e)) & (
                residual_norms(g_a)[0] < g_norm)
            first_ok = finite & (predictor | armijo(alpha0, e_a) | noise_ok)
            return alpha, j + 1, e_a, g_a, jnp.where(j == 0, first_ok, full_ok)

        alpha, j, e_new, g_new, full_ok = lax.while_loop(
            cond, trial, (alpha0, jnp.zeros((), jnp.int32), e, g, jnp.asarray(False)))
        k = j - 1
        u_new = take(alpha)
        ok = full_ok | (armijo(alpha, e_new) & jnp.all(jnp.isfinite(g_new)) & ~predictor)
        return u_new, e_new, g_new, jnp.where(full_ok, 0, k), ok

    def body(s: _State) -> _State:
        gap = jnp.where(fixed, u_target - s.u, 0.0)
        predictor = jnp.any(gap != 0)
        edofs = jnp.asarray(mesh.element_dofs)
        ke_exact = potential.element_hessians(s.u, data)
        g_free = jnp.where(free, s.g, 0.0)
        rhs = jnp.where(fixed, gap, -s.g)

        # Attempt 0: exact tangent; attempt 1: element-wise projected (PSD) tangent.
        def attempt(c):
            k, _, _ = c
            project = (k >= 1) | (config.hessian == "projected")
            ke = _project(ke_exact, project)
            diag = _diagonal(ke, edofs, s.u)
            springs = config.regularization * diag + jnp.finfo(dtype).tiny
            d, lin_status = linear_solve(mesh, ke, fixed, rhs, springs)
            d = jnp.where(fixed, gap, d)
            descent = predictor | (jnp.dot(g_free, d) < 0)
            # An INACCURATE solve (status 2: backward error above the solver rtol)
            # still gives a usable inexact-Newton direction; the line search guards it.
            ok = (lin_status != 1) & jnp.all(jnp.isfinite(d)) & descent
            return k + 1, jnp.where(ok, d, 0.0), ok

        n_attempts = 1 if config.hessian == "projected" else 2
        k_used, d, lin_ok = lax.while_loop(
            lambda c: ~c[2] & (c[0] < n_attempts), attempt,
            (jnp.zeros((), jnp.int32), jnp.zeros_like(s.u), jnp.asarray(False)),
        )
        n_proj = ((k_used >= 2) | (config.hessian == "projected")).astype(jnp.int32)
        alpha_max = potential.max_step(s.u, d, data)

        u_new, e_new, g_new, k, step_ok = line_search(s.u, s.e, s.g, d, alpha_max, predictor)
        accept = lin_ok & step_ok
        it = s.it + 1
        status = jnp.where(
            ~lin_ok, NewtonStatus.LINEAR_SOLVE_FAILED,
            jnp.where(~step_ok, NewtonStatus.LINE_SEARCH_FAILED,
                      jnp.where(it >= budget, NewtonStatus.BUDGET_EXHAUSTED,
                                NewtonStatus.CONVERGED)),
        ).astype(jnp.int32)
        conv = accept & converged(u_new, g_new)
        # Stationary to round-off: no step decreases E and the Newton decrement -g.d / 2 is
        # below the round-off of the energies this solve went through (a body unloaded during
        # the solve, where the force-relative tolerance asks for a gradient under the noise).
        # Or no step decreases E with the gradient within 10x the tolerance: the round-off
        # floor of the gradient itself (a body translated without load, where E is 0 up to
        # round-off and the floor of |g| sits at atol on some CPUs).
        e_scale = jnp.maximum(jnp.abs(s.e), jnp.abs(e_start))
        stationary = (lin_ok & ~step_ok & ~predictor
                      & ((-jnp.dot(g_free, d) <= 1e2 * eps * e_scale + jnp.finfo(dtype).tiny)
                         | converged(s.u, s.g, slack=10.0)))
        conv = conv | stationary
        status = jnp.where(conv, NewtonStatus.CONVERGED, status).astype(jnp.int32)
        return _State(
            u=jnp.where(accept, u_new, s.u), e=jnp.where(accept, e_new, s.e),
            g=jnp.where(accept, g_new, s.g), it=it,
            halvings=s.halvings + jnp.where(predictor, 0, k).astype(jnp.int32),
            projected=s.projected + n_proj,
            status=status, done=conv | ~accept | (it >= budget),
        )

    s = lax.while_loop(lambda s: ~s.done, body, state)
    return NewtonResult(s.u, s.status, s.it, s.halvings, s.projected, residual_norms(s.g)[0], s.e,
                        s.g)
