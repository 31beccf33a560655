"""Linear plane-stress elasticity on the structured Q4 mesh with SIMP interpolation.

Conventions:

* Plane stress. Thickness convention: the element stiffness is multiplied by the out-of-plane
  thickness ``t`` (mm), so loads are forces (N) on the slab of thickness ``t`` and springs are
  N/mm; ``t = 1`` gives the per-unit-thickness problem of top88 / Sigmund 1997.
* Units: lengths mm, Young's moduli MPa (N/mm^2), forces N, displacements mm, compliance N mm.
* SIMP: ``E(rho) = E_min + rho^p (E_0 - E_min)`` per element (``E_min = 1e-9 E_0`` allowed, and 0).
* Densities ``[nely, nelx]`` on the mesh (row 0 at the bottom), flattened by element id.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.solvers import SolveStatus, solve_spd

__all__ = [
    "FAILED_OBJECTIVE",
    "q4_stiffness",
    "physical_density",
    "young_modulus",
    "element_matrices",
    "solve",
    "evaluate",
    "objective",
    "objective_batch",
    "compliance_and_sensitivity",
    "volume_fraction",
]

_GAUSS = np.array([-1.0, 1.0]) / np.sqrt(3.0)
_XI = np.array([-1.0, 1.0, 1.0, -1.0])  # bottom-left, bottom-right, top-right, top-left
_ETA = np.array([-1.0, -1.0, 1.0, 1.0])


def q4_stiffness(hx: float, hy: float, nu: float, thickness: float = 1.0) -> np.ndarray:
    """Plane-stress stiffness of one ``hx x hy`` rectangular Q4 element for ``E = 1``.

    2x2 Gauss quadrature (exact for the rectangle). DOF order of ``mesh.element_dofs``:
    ``(ux, uy)`` of bottom-left, bottom-right, top-right, top-left nodes.

    Returns:
      float64 ``[8, 8]`` (N/mm per MPa of Young's modulus), symmetric positive semi-definite
      with the three rigid-body modes as its null space.
    """
    if not (hx > 0 and hy > 0 and thickness > 0):
        raise ValueError(
            f"q4_stiffness: hx, hy, thickness must be > 0, got {hx}, {hy}, {thickness}"
        )
    if not -1.0 < nu < 0.5:
        raise ValueError(f"q4_stiffness: nu must be in (-1, 0.5), got {nu}")
    c = np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, (1.0 - nu) / 2.0]]) / (1.0 - nu**2)
    ke = np.zeros((8, 8))
    for xi in _GAUSS:
        for eta in _GAUSS:
            dndx = _XI * (1.0 + eta * _ETA) / 4.0 * (2.0 / hx)
            dndy = _ETA * (1.0 + xi * _XI) / 4.0 * (2.0 / hy)
            b = np.zeros((3, 8))
            b[0, 0::2] = dndx
            b[1, 1::2] = dndy
            b[2, 0::2] = dndy
            b[2, 1::2] = dndx
            ke += b.T @ c @ b * (hx * hy / 4.0)
    return thickness * ke


# --- designs -> displacements and objectives --------------------------------------------------

#: Objective value reported for a design whose solve failed (singular: disconnected from the
#: supports). Finite, so that sorting and Pareto ranks stay well defined; far above any
#: objective of a solvable design at contrast 1e-9.
FAILED_OBJECTIVE = 1e30


def physical_density(problem, rho):
    """Densities with the problem's passive elements imposed: float64 ``[nely, nelx]`` in [0, 1]."""
    rho = jnp.asarray(rho, jnp.float64)
    if rho.shape[-2:] != problem.mesh.shape:
        raise ValueError(
            f"{problem.name}: rho must be [..., {problem.mesh.nely}, {problem.mesh.nelx}], "
            f"got {rho.shape}"
        )
    # Not jnp.clip: its gradient is 1/2 at rho == 0 or 1 exactly (ties of min/max), where
    # optimised designs sit; here the derivative stays 1 on [0, 1].
    rho = jnp.where(rho < 0.0, 0.0, jnp.where(rho > 1.0, 1.0, rho))
    rho = jnp.where(jnp.asarray(problem.passive_solid), 1.0, rho)
    return jnp.where(jnp.asarray(problem.passive_void), 0.0, rho)


def young_modulus(problem, rho):
    """Modified SIMP ``E = E_min + rho^p (E_0 - E_min)`` (MPa), ``[nely, nelx]``."""
    mat = problem.material
    return mat.e_min + physical_density(problem, rho) ** mat.penal * (mat.e0 - mat.e_min)


def element_matrices(problem, rho):
    """Element stiffness matrices ``[n_elements, 8, 8]`` (N/mm) of design ``rho [nely, nelx]``."""
    mesh, mat = problem.mesh, problem.material
    ke0 = jnp.asarray(q4_stiffness(mesh.hx, mesh.hy, mat.nu, mat.thickness))
    return young_modulus(problem, rho).reshape(-1)[:, None, None] * ke0


def solve(problem, rho):
    """Static displacements of one design (batch with ``jax.vmap``).

    Args:
      problem: a :class:`fem_jax.problems.Problem`.
      rho: float ``[nely, nelx]`` element densities in [0, 1] (clipped; passives imposed).

    Returns:
      ``(u, status)``: float64 ``[n_dofs]`` displacements (mm), int32
      :class:`fem_jax.solvers.SolveStatus`. With ``E_min = 0`` the DOFs of nodes that touch no
      material (and carry no spring) are eliminated (``u = 0`` there); a load on such a node, or a
      solid part that floats free of the supports, gives ``NOT_POSITIVE_DEFINITE``.
    """
    mesh = problem.mesh
    ke = element_matrices(problem, rho)
    fixed = jnp.asarray(problem.fixed)
    load = jnp.asarray(problem.load)
    springs = jnp.asarray(problem.springs)
    if problem.material.e_min == 0.0:
        stiff = young_modulus(problem, rho).reshape(-1) > 0.0
        touched = jnp.zeros(mesh.n_nodes, bool).at[jnp.asarray(mesh.elements)].max(
            jnp.broadcast_to(stiff[:, None], (mesh.n_elements, 4))
        )
        dead = ~jnp.repeat(touched, 2) & (springs == 0.0) & ~fixed
        fixed = fixed | dead
        loaded_dead = jnp.any(dead & (load != 0.0))
        u, status = solve_spd(mesh, ke, fixed, jnp.where(dead, 0.0, load), springs)
        status = jnp.where(loaded_dead, SolveStatus.NOT_POSITIVE_DEFINITE, status)
        return jnp.where(loaded_dead, 0.0, u), status.astype(jnp.int32)
    return solve_spd(mesh, ke, fixed, load, springs)


def evaluate(problem, rho):
    """Objective (minimised), status and displacements of one design.

    The objective is ``problem.output . u``: the compliance ``f . u`` (N mm) for ``kind ==
    "compliance"``, the output displacement (mm, signed so that the desired motion is negative)
    for ``kind == "mechanism"``. A failed solve (status ``NOT_POSITIVE_DEFINITE``) gets
    :data:`FAILED_OBJECTIVE`.

    Returns:
      ``(objective, status, u)``: float64 scalar, int32 scalar, float64 ``[n_dofs]``.
    """
    u, status = solve(problem, rho)
    value = jnp.dot(jnp.asarray(problem.output), u)
    failed = status == SolveStatus.NOT_POSITIVE_DEFINITE
    return jnp.where(failed, FAILED_OBJECTIVE, value), status, u


def objective(problem, rho):
    """Scalar objective of one design, minimised (see :func:`evaluate`); jit/vmap/grad-able.

    Example::

        p = fem_jax.problems.mbb_beam(60, 20)
        c, dc = jax.value_and_grad(lambda r: objective(p, r))(jnp.full(p.mesh.shape, 0.5))
    """
    return evaluate(problem, rho)[0]


def compliance_and_sensitivity(problem, rho):
    """Compliance ``f . u`` and its self-adjoint sensitivity ``-dE/drho u_e^T K0 u_e`` (88-line
    code), without a second solve. Equals ``jax.value_and_grad(objective)`` for compliance
    problems without prescribed displacements; ``[nely, nelx]`` gradient (zero on passives).
    """
    if problem.kind != "compliance":
        raise ValueError(f"compliance_and_sensitivity: {problem.name} is a {problem.kind} problem")
    mesh, mat = problem.mesh, problem.material
    c, status, u = evaluate(problem, rho)
    ke0 = jnp.asarray(q4_stiffness(mesh.hx, mesh.hy, mat.nu, mat.thickness))
    ue = u[jnp.asarray(mesh.element_dofs)]
    ce = jnp.einsum("ei,ij,ej->e", ue, ke0, ue).reshape(mesh.shape)
    dens = physical_density(problem, rho)
    dc = -mat.penal * (mat.e0 - mat.e_min) * dens ** (mat.penal - 1) * ce
    dc = jnp.where(jnp.asarray(problem.design_mask), dc, 0.0)
    return c, jnp.where(status == SolveStatus.NOT_POSITIVE_DEFINITE, 0.0, dc)


def objective_batch(problem, rhos, batch_size: int | None = None):
    """Objectives of designs ``rhos [B, nely, nelx]`` -> ``[B]``: ``vmap`` over chunks of
    ``batch_size`` designs, ``lax.map`` over the chunks (``None``: one ``vmap`` over all).

    On a GPU use large chunks; on a CPU ``batch_size=1`` (one design at a time) is fastest and
    needs the least memory (a 200x100 design's factors take 130 MB).
    """
    one = functools.partial(objective, problem)
    if batch_size is None or batch_size >= rhos.shape[0]:
        return jax.vmap(one)(rhos)
    return jax.lax.map(one, rhos, batch_size=int(batch_size))


def volume_fraction(problem, rho):
    """Mean physical density (passives imposed), float64 scalar."""
    return jnp.mean(physical_density(problem, rho))
