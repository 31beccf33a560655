"""SIMP reference optimiser: density or sensitivity filter, optimality-criteria updates.

Follows the 88-line code (Andreassen et al. 2011) for compliance and the mechanism version of
the 99-line code (Bendsoe & Sigmund 2003, Sec. 2.6; Sigmund 1997) for compliant mechanisms:

* compliance: ``x_new = clip(x * sqrt(-dc / (lambda dv)), x -+ move, [x_min, 1])``, move 0.2;
* mechanisms: ``x_new = clip(x * max(1e-10, -dc / (lambda dv))^eta, x -+ move, [x_min, 1])``,
  damping ``eta = 0.3``, move 0.1 (the objective's sensitivities change sign);

``lambda`` by bisection on the volume constraint ``mean(x_phys) <= volfrac``, stopping when the
largest design change falls below ``tol`` (0.01) or after ``n_iter`` iterations. The finite
element analysis and sensitivities come from :func:`fem_jax.linear.objective` and ``jax.grad``
(adjoint through the exact solver); the update itself runs in numpy (it is not a hot path).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax import linear
from fem_jax.solvers import SolveStatus
from fem_jax.topopt.filters import filter_matrix

__all__ = ["SimpResult", "simp"]


@dataclasses.dataclass(frozen=True)
class SimpResult:
    """Outcome of :func:`simp`.

    Attributes:
      rho: float64 ``[nely, nelx]`` physical densities of the last design (passives imposed).
      x: float64 ``[nely, nelx]`` design variables (before the density filter).
      objective: float, the objective of ``rho`` (minimised; compliance N mm or output mm).
      history: float64 ``[n]`` objective at each iteration (of the design analysed there).
      volume: float64 ``[n]`` volume fraction at each iteration.
      change: float64 ``[n]`` largest design change at each iteration.
      converged: whether ``change < tol`` was reached. n_iter: iterations run.
      seconds: wall time (s) including compilation.
    """

    rho: np.ndarray
    x: np.ndarray
    objective: float
    history: np.ndarray
    volume: np.ndarray
    change: np.ndarray
    converged: bool
    n_iter: int
    seconds: float


def simp(problem, n_iter: int = 200, *, rmin: float = 1.5, filter: str = "density",
         volfrac: float | None = None, move: float | None = None, damping: float | None = None,
         x_min: float | None = None, tol: float = 0.01, x0=None,
         verbose: bool = False) -> SimpResult:
    """Optimise densities on ``problem`` with SIMP + OC (see module doc).

    Args:
      problem: a :class:`fem_jax.problems.Problem` (its material gives E_0, E_min, nu, penal).
      n_iter: maximum number of iterations.
      rmin: filter radius in elements. filter: ``"density"`` or ``"sensitivity"``.
      volfrac: volume limit (default ``problem.volfrac``).
      move, damping, x_min: OC move limit, exponent and lower bound (defaults: 0.2, 0.5, 0 for
        compliance; 0.1, 0.3, 1e-3 for mechanisms).
      tol: stop when ``max |x_new - x| < tol``. x0: initial design (default uniform volfrac).
      verbose: print one line per iteration.

    Returns:
      :class:`SimpResult`.

    Example::

        res = simp(fem_jax.problems.mbb_beam(60, 20, volfrac=0.5), rmin=2.4)
    """
    if filter not in ("density", "sensitivity"):
        raise ValueError(f"simp: filter must be 'density' or 'sensitivity', got {filter!r}")
    if not (isinstance(n_iter, (int, np.integer)) and n_iter >= 1):
        raise ValueError(f"simp: n_iter must be an integer >= 1, got {n_iter!r}")
    mech = problem.kind == "mechanism"
    volfrac = problem.volfrac if volfrac is None else float(volfrac)
    move = (0.1 if mech else 0.2) if move is None else float(move)
    damping = (0.3 if mech else 0.5) if damping is None else float(damping)
    x_min = (1e-3 if mech else 0.0) if x_min is None else float(x_min)
    if not 0.0 < volfrac <= 1.0:
        raise ValueError(f"simp: volfrac must be in (0, 1], got {volfrac}")

    t0 = time.perf_counter()
    mesh = problem.mesh
    shape, n_el = mesh.shape, mesh.n_elements
    h, hs = filter_matrix(mesh.nelx, mesh.nely, rmin)
    void = np.asarray(problem.passive_void).reshape(-1)
    solid = np.asarray(problem.passive_solid).reshape(-1)
    design = ~(void | solid)

    def impose(v):
        return np.where(solid, 1.0, np.where(void, 0.0, v))

    def physical(v):
        return impose(h @ v / hs if filter == "density" else v)

    if mech:
        value_and_grad = jax.jit(jax.value_and_grad(lambda r: linear.evaluate(problem, r)[0]))
    else:  # compliance is self-adjoint: the closed form spares the adjoint solve
        value_and_grad = jax.jit(lambda r: linear.compliance_and_sensitivity(problem, r))
    status_of = jax.jit(lambda r: linear.evaluate(problem, r)[1])

    x = impose(np.full(n_el, volfrac) if x0 is None else np.asarray(x0, float).reshape(-1))
    x_phys = physical(x)
    hist, vols, changes = [], [], []
    converged = False
    for it in range(n_iter):
        c, dc = value_and_grad(jnp.asarray(x_phys.reshape(shape)))
        c, dc = float(c), np.asarray(dc).reshape(-1)
        dv = np.ones(n_el)
        if filter == "sensitivity":
            dc = h @ (x * dc) / hs / np.maximum(1e-3, x)
        else:
            dc = h @ (dc / hs)
            dv = h @ (dv / hs)
        l1, l2 = 0.0, 1e9
        while l2 - l1 > 1e-3 * (l1 + l2) and l2 > 1e-30:  # l2 -> 0: volume bound inactive
            lmid = 0.5 * (l1 + l2)
            if mech:
                b = np.maximum(1e-10, -dc / (dv * lmid)) ** damping
            else:
                b = np.sqrt(np.maximum(0.0, -dc / (dv * lmid)))
            x_new = np.clip(np.clip(x * b, x - move, x + move), x_min, 1.0)
            x_new = np.where(design, x_new, x)
            phys_new = physical(x_new)
            if phys_new.mean() > volfrac:
                l1 = lmid
            else:
                l2 = lmid
        change = float(np.max(np.abs(x_new - x)))
        hist.append(c)
        vols.append(float(x_phys.mean()))
        changes.append(change)
        if verbose:
            print(f" it {it + 1:4d}  obj {c:11.4f}  vol {x_phys.mean():6.3f}  ch {change:6.3f}")
        x, x_phys = x_new, phys_new
        if change < tol:
            converged = True
            break
    rho = x_phys.reshape(shape)
    final = float(value_and_grad(jnp.asarray(rho))[0])
    if int(status_of(jnp.asarray(rho))) == SolveStatus.NOT_POSITIVE_DEFINITE:
        final = linear.FAILED_OBJECTIVE
    return SimpResult(rho, x.reshape(shape), final, np.array(hist), np.array(vols),
                      np.array(changes), converged, len(hist), time.perf_counter() - t0)
