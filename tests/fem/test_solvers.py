"""Tests of the exact solvers (block-tridiagonal Cholesky, LAPACK banded Cholesky of the free
DOFs) against scipy's sparse direct solver."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

import fem_jax  # noqa: F401  (enables float64)
from fem_jax.linear import q4_stiffness
from fem_jax.mesh import StructuredMesh
from fem_jax.solvers import SolveStatus, backward_error, block_layout, matvec, solve_spd


@pytest.fixture(params=["block", "banded"])
def solve(request):
    """``solve_spd`` with each method."""
    return functools.partial(solve_spd, method=request.param)


def _assemble(mesh, ke, spring=None):
    ed = mesh.element_dofs
    rows = np.repeat(ed, 8, axis=1).ravel()
    cols = np.tile(ed, (1, 8)).ravel()
    k = sp.csr_matrix((np.asarray(ke).ravel(), (rows, cols)), shape=(mesh.n_dofs,) * 2)
    return k if spring is None else k + sp.diags(spring)


def _reference(mesh, ke, fixed, rhs, spring=None):
    k = _assemble(mesh, ke, spring)
    free = ~fixed
    u = np.where(fixed, rhs, 0.0)
    b = rhs[free] - k[free][:, fixed] @ rhs[fixed]
    u[free] = spl.spsolve(k[free][:, free].tocsc(), b)
    return u


def _bars(mesh, segments, half_width):
    """Density 1 within ``half_width`` of line segments, else 0 (a decoded-graph-like design)."""
    c = mesh.centroids.reshape(-1, 2)
    rho = np.zeros(mesh.n_elements)
    for a, b in segments:
        a, b = np.asarray(a, float), np.asarray(b, float)
        t = np.clip((c - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        rho[np.linalg.norm(c - (a + t[:, None] * (b - a)), axis=1) <= half_width] = 1.0
    return rho


def _problem(nelx, nely, seed=0):
    mesh = StructuredMesh(nelx, nely, 2.0 * nelx, 1.5 * nely)  # non-square elements
    rng = np.random.default_rng(seed)
    e = 1e-3 + rng.random(mesh.n_elements) ** 3
    ke = e[:, None, None] * q4_stiffness(mesh.hx, mesh.hy, 0.3)
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    rhs = rng.standard_normal(mesh.n_dofs)
    rhs[fixed] = 0.01 * rng.standard_normal(fixed.sum())  # prescribed displacements
    spring = np.zeros(mesh.n_dofs)
    spring[mesh.dofs(mesh.edge_nodes("right"), "x")] = 0.3
    return mesh, ke, fixed, rhs, spring


@pytest.mark.parametrize("shape", [(7, 4), (3, 8), (5, 5)])
def test_matches_scipy_spsolve(shape, solve):
    mesh, ke, fixed, rhs, spring = _problem(*shape)
    u, status = jax.jit(lambda k, r, s: solve(mesh, k, fixed, r, s))(ke, rhs, spring)
    ref = _reference(mesh, ke, fixed, rhs, spring)
    assert int(status) == SolveStatus.OK
    np.testing.assert_allclose(np.asarray(u), ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    np.testing.assert_array_equal(np.asarray(u)[fixed], rhs[fixed])


def test_block_layout_is_a_permutation():
    for mesh in (StructuredMesh(6, 3), StructuredMesh(2, 5)):
        lay = block_layout(mesh)
        assert lay.n_blocks * lay.block_size == mesh.n_dofs
        np.testing.assert_array_equal(lay.perm[lay.pos], np.arange(mesh.n_dofs))
        assert lay.block_size == 2 * (min(mesh.nelx, mesh.nely) + 1)


def test_matvec_matches_assembled_matrix():
    mesh, ke, _, rhs, spring = _problem(4, 3)
    np.testing.assert_allclose(
        np.asarray(matvec(mesh, ke, rhs, spring)), _assemble(mesh, ke, spring) @ rhs, rtol=1e-12
    )


@pytest.mark.parametrize("shape", [(60, 20), (20, 40)])
def test_void_heavy_design_at_contrast_1e9(shape, solve):
    """Bars of solid in a void background (70-80 % void, E_min = 1e-9): residual below 1e-8."""
    nelx, nely = shape
    mesh = StructuredMesh.unit_elements(nelx, nely)
    mid = (nelx, nely / 2)
    segs = [((0, 0), mid), ((0, nely), mid), ((nelx / 2, 0), (nelx / 2, nely))]
    rho = _bars(mesh, segs, 1.5)
    assert rho.mean() < 0.4
    ke = (1e-9 + rho**3 * (1 - 1e-9))[:, None, None] * q4_stiffness(1.0, 1.0, 0.3)
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    rhs = np.zeros(mesh.n_dofs)
    rhs[2 * mesh.node_id(nelx, nely // 2) + 1] = -1.0
    u, status = jax.jit(lambda k: solve(mesh, k, fixed, rhs))(ke)
    assert int(status) == SolveStatus.OK
    k = _assemble(mesh, ke)
    free = ~fixed
    res = np.linalg.norm(rhs[free] - k[free][:, free] @ np.asarray(u)[free]) / np.linalg.norm(rhs)
    assert res < 1e-8
    ref = _reference(mesh, ke, fixed, rhs)
    np.testing.assert_allclose(np.asarray(u), ref, atol=1e-8 * np.abs(ref).max())


@pytest.mark.parametrize("void", [0.0, 0.3, 0.5, 0.7, 0.9])
def test_status_tells_good_solves_from_bad_ones(void, solve):
    """Random pixel patterns up to 90 % void at contrast 1e-9 are ill-conditioned (relative
    residuals far above round-off, up to 1e-4) but solved backward-stably: backward error about
    1e-16 for our solve and for SuperLU's alike, status OK. An answer 1e-8 away from the
    solution is not the exact solution of any nearby system: its backward error is above the
    INACCURATE threshold (1e-10)."""
    mesh = StructuredMesh.unit_elements(30, 10)
    rho = np.where(np.random.default_rng(int(10 * void)).random(mesh.n_elements) < void, 0, 1.0)
    ke = (1e-9 + rho * (1 - 1e-9))[:, None, None] * q4_stiffness(1.0, 1.0, 0.3)
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    rhs = np.zeros(mesh.n_dofs)
    rhs[2 * mesh.node_id(30, 5) + 1] = -1.0
    u, status = jax.jit(lambda k: solve(mesh, k, fixed, rhs))(ke)
    assert int(status) == SolveStatus.OK
    assert float(backward_error(mesh, ke, fixed, rhs, u)) < 1e-14
    k = _assemble(mesh, ke)
    free = ~fixed
    u_lu = np.zeros(mesh.n_dofs)
    u_lu[free] = spl.splu(k[free][:, free].tocsc(), permc_spec="MMD_AT_PLUS_A").solve(rhs[free])
    assert float(backward_error(mesh, ke, fixed, rhs, u_lu)) < 1e-14
    if void >= 0.5:  # ill-conditioned: the plain relative residual is far above round-off
        r = rhs[free] - k[free][:, free] @ np.asarray(u)[free]
        assert np.linalg.norm(r) / np.linalg.norm(rhs) > 1e-11
    wrong = np.asarray(u) * (1 + 1e-8 * np.random.default_rng(0).standard_normal(mesh.n_dofs))
    assert float(backward_error(mesh, ke, fixed, rhs, wrong)) > 1e-10
    # The status is that test: with a threshold below round-off every solve is INACCURATE.
    _, strict = solve(mesh, ke, fixed, rhs, rtol=1e-18)
    assert int(strict) == SolveStatus.INACCURATE


def test_floating_structure_returns_status_and_zero_gradient(solve):
    mesh = StructuredMesh(4, 2)
    ke = jnp.broadcast_to(jnp.asarray(q4_stiffness(mesh.hx, mesh.hy, 0.3)), (8, 8, 8))
    fixed = np.zeros(mesh.n_dofs, bool)  # no supports: three rigid-body modes
    rhs = np.ones(mesh.n_dofs)
    u, status = solve(mesh, ke, fixed, rhs)
    assert int(status) == SolveStatus.NOT_POSITIVE_DEFINITE
    np.testing.assert_array_equal(np.asarray(u), 0.0)
    g = jax.grad(lambda k: jnp.sum(solve(mesh, k, fixed, rhs)[0] ** 2))(ke)
    assert np.all(np.isfinite(np.asarray(g)))
    # A zero-stiffness (E_min = 0) element region that carries a load is singular as well.
    ke0 = ke.at[-1].set(0.0).at[-2].set(0.0)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    _, status = solve(mesh, ke0, fixed, rhs)
    assert int(status) == SolveStatus.NOT_POSITIVE_DEFINITE


def test_vmap_matches_single_solves(solve):
    mesh, ke, fixed, rhs, spring = _problem(6, 3)
    scales = jnp.array([1.0, 2.0, 0.5])
    kes = scales[:, None, None, None] * ke
    us, sts = jax.jit(jax.vmap(lambda k: solve(mesh, k, fixed, rhs, spring)))(kes)
    for i in range(3):
        u, st = jax.jit(lambda k: solve(mesh, k, fixed, rhs, spring))(kes[i])
        np.testing.assert_allclose(np.asarray(us[i]), np.asarray(u), rtol=1e-12, atol=1e-14)
        assert int(sts[i]) == int(st) == SolveStatus.OK


def test_gradients_match_central_differences(solve):
    mesh, ke, fixed, rhs, spring = _problem(5, 3, seed=1)
    rng = np.random.default_rng(2)
    w = jnp.asarray(rng.standard_normal(mesh.n_dofs))

    def loss(scale, spr, r):
        u, _ = solve(mesh, scale[:, None, None] * ke, fixed, r, spr)
        return jnp.dot(w, u) + jnp.sum(u**2)

    args = (jnp.ones(mesh.n_elements), jnp.asarray(spring), jnp.asarray(rhs))
    grads = jax.grad(loss, argnums=(0, 1, 2))(*args)
    for i, g in enumerate(grads):
        d = jnp.asarray(rng.standard_normal(args[i].shape))
        if i == 1:  # perturb only the existing springs (keeps K positive definite)
            d = jnp.abs(d) * (args[1] > 0)
        h = 1e-5
        plus = list(args)
        minus = list(args)
        plus[i] = args[i] + h * d
        minus[i] = args[i] - h * d
        fd = (loss(*plus) - loss(*minus)) / (2 * h)
        np.testing.assert_allclose(float(jnp.dot(g, d)), float(fd), rtol=1e-5)


def test_bad_shapes_raise():
    mesh, ke, fixed, rhs, _ = _problem(3, 2)
    with pytest.raises(ValueError, match="element_matrices"):
        solve_spd(mesh, ke[:-1], fixed, rhs)
    with pytest.raises(ValueError, match="rhs"):
        solve_spd(mesh, ke, fixed, rhs[:-1])
    with pytest.raises(ValueError, match="mesh"):
        solve_spd("mesh", ke, fixed, rhs)
