"""The host banded Cholesky of the free DOFs (fem_jax.banded) against dense solves: designs with
holes, islands, a single element and densities either side of the void threshold, the Newton
systems of the simulator (void nodes eliminated), and coupled two-body systems."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fem_jax  # noqa: F401  (enables float64)
from fem_jax.banded import banded_solve
from fem_jax.coupled import TwoBodySystem, coupled_solve, system_band_layout
from fem_jax.hyperelastic import ElasticTerm
from fem_jax.mesh import StructuredMesh
from fem_jax.potential import CoupledHessian
from fem_jax.solvers import SolveStatus, backward_error, mesh_band_layout, solve_spd


def _dense(n, element_dofs, ke, springs, pairs=None, pair_dofs=None):
    k = np.zeros((n, n))
    for e, d in enumerate(np.asarray(element_dofs)):
        k[np.ix_(d, d)] += np.asarray(ke[e])
    if pairs is not None:
        for p, d in zip(np.asarray(pairs), np.asarray(pair_dofs), strict=True):
            np.add.at(k, (d[:, None], d[None, :]), p)
    return k + np.diag(springs)


def _design(kind, mesh):
    rho = np.zeros((mesh.nely, mesh.nelx))
    if kind == "holes":  # a plate with two holes, on the left support
        rho[:, :14] = 1.0
        rho[2:5, 3:6] = 0.0
        rho[6:9, 8:11] = 0.0
    elif kind == "island":  # a supported bar and a free square in the void
        rho[4:7, :10] = 1.0
        rho[1:4, 13:17] = 0.8
    elif kind == "single":  # one element touching the support
        rho[5, 0] = 1.0
    else:  # faint material either side of node_threshold = 0.01 along a bar's edges
        rho[4:7, :16] = 1.0
        rho[3, :16] = np.linspace(0.005, 0.02, 16)
        rho[7, :16] = np.linspace(0.02, 0.005, 16)
    return rho


@pytest.mark.parametrize("kind", ["holes", "island", "single", "threshold"])
def test_free_dof_solve_matches_dense_solve(kind):
    """Newton's systems: void nodes eliminated, the rest solved exactly (backward error at
    round-off, forward error at the dense solve's) by factoring the free DOFs only."""
    mesh = StructuredMesh(18, 11, 18.0, 11.0)
    rho = jnp.asarray(_design(kind, mesh))
    term = ElasticTerm.create(mesh)
    data = {"densities": rho}
    rng = np.random.default_rng(3)
    u = jnp.asarray(0.002 * rng.standard_normal(mesh.n_dofs))  # a positive definite tangent
    active = np.asarray(term.active_dofs(data))
    u = jnp.where(active, u, 0.0)
    ke = term.element_hessians(u, data)
    fixed = ~active
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    rhs = rng.standard_normal(mesh.n_dofs)
    x, status = jax.jit(lambda k: solve_spd(mesh, k, fixed, rhs, method="banded"))(ke)
    assert int(status) == SolveStatus.OK
    assert float(backward_error(mesh, ke, fixed, rhs, x)) < 1e-15
    free = ~fixed
    assert free.sum() < 0.9 * mesh.n_dofs  # the void is not factored
    k = _dense(mesh.n_dofs, mesh.element_dofs, ke, np.zeros(mesh.n_dofs))
    ref = rhs.copy()
    ref[free] = np.linalg.solve(k[np.ix_(free, free)], rhs[free] - k[np.ix_(free, fixed)]
                                @ rhs[fixed])
    cond = np.linalg.cond(k[np.ix_(free, free)])
    tol = 1e-10 if cond < 1e5 else 1e-15 * cond  # the island: grounded by e_min springs
    np.testing.assert_allclose(np.asarray(x), ref, rtol=0, atol=tol * np.abs(ref).max())
    block, _ = solve_spd(mesh, ke, fixed, rhs, method="block")
    np.testing.assert_allclose(np.asarray(x), np.asarray(block), rtol=0,
                               atol=tol * np.abs(ref).max())


def test_no_free_dof_and_singular_blocks():
    mesh = StructuredMesh(4, 3)
    ke = jnp.zeros((mesh.n_elements, 8, 8))
    rhs = jnp.arange(mesh.n_dofs, dtype=float)
    lay = mesh_band_layout(mesh)
    x, ok = banded_solve(lay, ke, jnp.zeros(mesh.n_dofs), jnp.zeros(mesh.n_dofs), rhs)
    assert bool(ok)
    np.testing.assert_array_equal(np.asarray(x), np.asarray(rhs))  # everything held
    free = jnp.ones(mesh.n_dofs).at[0].set(0.0)
    x, ok = banded_solve(lay, ke, free, jnp.zeros(mesh.n_dofs), rhs)  # zero stiffness
    assert not bool(ok)
    np.testing.assert_array_equal(np.asarray(x), 0.0)
    ke_nan = ke.at[0].set(jnp.nan)
    x, ok = banded_solve(lay, ke_nan, free, jnp.ones(mesh.n_dofs), rhs)
    assert not bool(ok) and np.all(np.isfinite(np.asarray(x)))


def _coupled_system(seed, duplicate):
    """Two meshes side by side with random PSD element matrices and coupling blocks between
    elements near the interface (``duplicate``: blocks within one body sharing nodes, as
    self-contact makes)."""
    body, other = StructuredMesh(6, 4, 6.0, 4.0), StructuredMesh(4, 2, 2.0, 1.0)
    coords = other.coords + np.array([6.2, 1.0])
    system = TwoBodySystem(body, other, coords)
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((system.n_elements, 8, 8))
    el = np.einsum("eij,ekj->eik", a, a) + 1e-3 * np.eye(8)
    n_pairs = 5
    contact = np.zeros_like(el)
    pairs, dofs = [], []
    edofs = system.element_dofs
    for p in range(n_pairs):
        b = rng.standard_normal((16, 3))
        blk = b @ b.T  # PSD: its diagonal blocks go to the elements, the rest to the pair
        e1 = body.nelx * (p % body.nely) + body.nelx - 1  # body column at the interface
        e2 = body.n_elements + other.nelx * (p % other.nely) if not duplicate else e1 - 1
        contact[e1] += blk[:8, :8]
        contact[e2] += blk[8:, 8:]
        blk[:8, :8] = 0.0
        blk[8:, 8:] = 0.0
        pairs.append(blk)
        dofs.append(np.concatenate([edofs[e1], edofs[e2]]))
    contact, pairs = jnp.asarray(contact), jnp.asarray(np.stack(pairs))
    hess = CoupledHessian(jnp.asarray(el), contact, pairs, jnp.asarray(np.stack(dofs), jnp.int32),
                          contact, pairs)  # PSD already: its projection is itself
    return system, hess


@pytest.mark.parametrize("duplicate", [False, True])
def test_coupled_direct_solve_matches_dense_and_pcg(duplicate):
    system, hess = _coupled_system(1, duplicate)
    n = system.n_dofs
    rng = np.random.default_rng(2)
    fixed = np.zeros(n, bool)
    fixed[system.body.dofs(system.body.edge_nodes("left"))] = True
    fixed[rng.random(n) < 0.2] = True
    rhs = rng.standard_normal(n)
    springs = np.full(n, 1e-9)
    k = _dense(n, system.element_dofs, hess.elements + hess.contact, springs, hess.pairs,
               hess.pair_dofs)
    free = ~fixed
    ref = rhs.copy()
    ref[free] = np.linalg.solve(k[np.ix_(free, free)], rhs[free] - k[np.ix_(free, fixed)]
                                @ rhs[fixed])
    for method in ("banded", "pcg"):
        x, status = jax.jit(lambda h, m=method: coupled_solve(system, h, jnp.asarray(fixed),
                                                             jnp.asarray(rhs), jnp.asarray(
                                                                 springs), method=m))(hess)
        assert int(status) == SolveStatus.OK, method
        np.testing.assert_allclose(np.asarray(x), ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    lay = system_band_layout(system)
    assert sorted(lay.order.tolist()) == list(range(n))
