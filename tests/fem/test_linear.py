"""Linear plane-stress elasticity: element matrix, patch test, beam theory, gradients, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

import fem_jax  # noqa: F401  (float64)
from fem_jax import linear, problems
from fem_jax.mesh import StructuredMesh
from fem_jax.problems import Material, Problem
from fem_jax.solvers import SolveStatus, solve_spd


def _top88_ke(nu):
    """Closed-form unit-square Q4 matrix of the 88-line code (Andreassen et al. 2011)."""
    a11 = np.array([[12, 3, -6, -3], [3, 12, 3, 0], [-6, 3, 12, -3], [-3, 0, -3, 12]])
    a12 = np.array([[-6, -3, 0, 3], [-3, -6, -3, -6], [0, -3, -6, 3], [3, -6, 3, -6]])
    b11 = np.array([[-4, 3, -2, 9], [3, -4, -9, 4], [-2, -9, -4, -3], [9, 4, -3, -4]])
    b12 = np.array([[2, -3, 4, -9], [-3, 2, 9, -2], [4, 9, 2, 3], [-9, -2, 3, 2]])
    return (np.block([[a11, a12], [a12.T, a11]]) + nu * np.block([[b11, b12], [b12.T, b11]])) / (
        24 * (1 - nu**2)
    )


@pytest.mark.parametrize("nu", [0.3, 0.45, 0.0])
def test_q4_matches_top88_closed_form(nu):
    np.testing.assert_allclose(linear.q4_stiffness(1.0, 1.0, nu), _top88_ke(nu), atol=1e-14)


def test_q4_properties():
    ke = linear.q4_stiffness(2.0, 0.5, 0.3, thickness=3.0)
    np.testing.assert_allclose(ke, ke.T, atol=1e-14)
    w = np.linalg.eigvalsh(ke)
    assert np.sum(np.abs(w) < 1e-12 * w.max()) == 3 and w.min() > -1e-12
    # Rigid-body modes: two translations and a rotation about the centre.
    x = np.array([-1.0, 1.0, 1.0, -1.0])
    y = np.array([-0.25, -0.25, 0.25, 0.25])
    for mode in (np.tile([1.0, 0.0], 4), np.tile([0.0, 1.0], 4), np.stack([-y, x], 1).ravel()):
        np.testing.assert_allclose(ke @ mode, 0.0, atol=1e-13)
    np.testing.assert_allclose(ke, 3.0 * linear.q4_stiffness(4.0, 1.0, 0.3), atol=1e-13)
    with pytest.raises(ValueError, match="nu"):
        linear.q4_stiffness(1.0, 1.0, 0.5)


def test_assembled_stiffness_is_symmetric_with_three_rigid_modes():
    mesh = StructuredMesh(5, 3, 2.5, 1.0)
    rng = np.random.default_rng(0)
    e = 0.1 + rng.random(mesh.n_elements)
    ke = e[:, None, None] * linear.q4_stiffness(mesh.hx, mesh.hy, 0.3)
    ed = mesh.element_dofs
    k = sp.csr_matrix(
        (ke.ravel(), (np.repeat(ed, 8, 1).ravel(), np.tile(ed, (1, 8)).ravel())),
        shape=(mesh.n_dofs,) * 2,
    ).toarray()
    np.testing.assert_allclose(k, k.T, atol=1e-14)
    w = np.linalg.eigvalsh(k)
    assert np.sum(np.abs(w) < 1e-10 * w.max()) == 3


def _custom(mesh, fixed, load, e_min=1e-9):
    z = np.zeros(mesh.n_dofs)
    none = np.zeros(mesh.shape, bool)
    return Problem("custom", mesh, fixed, load, z, load.copy(), "compliance", 1.0, none,
                   none.copy(), Material(e0=1.0, e_min=e_min, nu=0.3), -1)


def test_patch_test_uniform_tension():
    """Constant stress sigma on a rectangle of non-square elements is reproduced exactly."""
    mesh = StructuredMesh(6, 4, 3.0, 1.6, x0=1.0, y0=-0.5)
    sigma, nu = 0.7, 0.3
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"), "x")] = True
    fixed[2 * mesh.node_id(0, 0) + 1] = True
    load = np.zeros(mesh.n_dofs)
    right = mesh.edge_nodes("right")
    yr = mesh.coords[right, 1]
    w = np.full(right.size, mesh.hy)
    w[(yr == yr.min()) | (yr == yr.max())] = mesh.hy / 2  # consistent nodal loads
    load[2 * right] = sigma * w
    u, status = linear.solve(_custom(mesh, fixed, load), np.ones(mesh.shape))
    assert int(status) == SolveStatus.OK
    x, y = mesh.coords[:, 0] - mesh.x0, mesh.coords[:, 1] - mesh.y0
    np.testing.assert_allclose(np.asarray(u)[0::2], sigma * x, atol=1e-12)
    np.testing.assert_allclose(np.asarray(u)[1::2], -nu * sigma * y, atol=1e-12)


def test_patch_test_prescribed_linear_field():
    """Interior nodes reproduce any linear displacement prescribed on the boundary."""
    mesh = StructuredMesh(5, 4, 2.0, 1.5)
    x, y = mesh.coords.T
    exact = np.stack([0.01 + 0.02 * x - 0.03 * y, -0.02 + 0.015 * x + 0.04 * y], 1).ravel()
    boundary = np.unique(np.concatenate([mesh.edge_nodes(e) for e in ("left", "right",
                                                                      "bottom", "top")]))
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(boundary)] = True
    ke = np.broadcast_to(linear.q4_stiffness(mesh.hx, mesh.hy, 0.3), (mesh.n_elements, 8, 8))
    u, status = solve_spd(mesh, ke, fixed, np.where(fixed, exact, 0.0))
    assert int(status) == SolveStatus.OK
    np.testing.assert_allclose(np.asarray(u), exact, atol=1e-13)


def _cantilever_tip(nely, length=8.0, depth=1.0, p=1.0, nu=0.3):
    """Tip deflection of a Q4 cantilever against Timoshenko & Goodier's plane-stress solution
    (parabolic end shear ``P``; exact displacements imposed on the clamped end)."""
    nelx = int(round(nely * length / depth))
    mesh = StructuredMesh(nelx, nely, length, depth, 0.0, -depth / 2)
    inertia = depth**3 / 12

    def exact(x, y):  # E = 1; load -P (downwards) at x = length
        ux = p * y / (6 * inertia) * ((6 * length - 3 * x) * x + (2 + nu) * (y**2 - depth**2 / 4))
        uy = -p / (6 * inertia) * (3 * nu * y**2 * (length - x)
                                   + (4 + 5 * nu) * depth**2 * x / 4 + (3 * length - x) * x**2)
        return ux, uy

    fixed = np.zeros(mesh.n_dofs, bool)
    left = mesh.edge_nodes("left")
    fixed[mesh.dofs(left)] = True
    rhs = np.zeros(mesh.n_dofs)
    ux, uy = exact(*mesh.coords[left].T)
    rhs[2 * left], rhs[2 * left + 1] = ux, uy
    # Consistent nodal loads of the traction t_y = -P/(2I) (D^2/4 - y^2) on the right edge.
    right = mesh.edge_nodes("right")
    g = np.array([-1.0, 1.0]) / np.sqrt(3.0)
    for a, b in zip(right[:-1], right[1:], strict=True):
        ya, yb = mesh.coords[a, 1], mesh.coords[b, 1]
        for s in g:
            yq = (ya + yb) / 2 + s * (yb - ya) / 2
            t = -p / (2 * inertia) * (depth**2 / 4 - yq**2) * (yb - ya) / 2
            rhs[2 * a + 1] += t * (1 - s) / 2
            rhs[2 * b + 1] += t * (1 + s) / 2
    ke = np.broadcast_to(linear.q4_stiffness(mesh.hx, mesh.hy, nu), (mesh.n_elements, 8, 8))
    u, status = solve_spd(mesh, ke, fixed, rhs)
    assert int(status) == SolveStatus.OK
    tip = mesh.nearest_node((length, 0.0))
    return float(u[2 * tip + 1]), exact(length, 0.0)[1]


def test_cantilever_converges_to_beam_theory_at_second_order():
    nu, length, depth = 0.3, 8.0, 1.0
    results = [_cantilever_tip(n, length, depth, nu=nu) for n in (2, 4, 8)]
    exact = results[0][1]
    # Timoshenko & Goodier = Euler-Bernoulli + a shear term (4 + 5 nu) P L / (2 E D).
    euler = -length**3 / (3 * depth**3 / 12)
    np.testing.assert_allclose(exact, euler - (4 + 5 * nu) * length / (2 * depth), rtol=1e-12)
    errors = np.array([abs(tip - exact) for tip, _ in results])
    rates = np.log2(errors[:-1] / errors[1:])
    assert np.all(rates > 1.8), rates  # Q4 displacements converge at O(h^2)
    assert errors[-1] / abs(exact) < 0.01
    assert abs(results[-1][0] - euler) / abs(euler) < 0.05  # slender beam: close to E-B


def _random_field(problem, seed, low=0.1):
    rng = np.random.default_rng(seed)
    return jnp.asarray(low + (1 - low) * rng.random(problem.mesh.shape))


SMALL = [problems.mbb_beam(12, 4), problems.force_inverter(10, 5),
         problems.compliant_gripper(12, 6)]


@pytest.mark.parametrize("problem", SMALL, ids=lambda p: p.name)
def test_gradient_matches_central_differences(problem):
    rho = _random_field(problem, 0)
    f = jax.jit(lambda r: linear.objective(problem, r))
    g = np.asarray(jax.jit(jax.grad(lambda r: linear.objective(problem, r)))(rho))
    rng = np.random.default_rng(1)
    d = jnp.asarray(rng.standard_normal(problem.mesh.shape) * problem.design_mask)
    h = 1e-5
    fd = (float(f(rho + h * d)) - float(f(rho - h * d))) / (2 * h)
    np.testing.assert_allclose(np.sum(g * d), fd, rtol=1e-5)
    # Element-wise on a few entries. Small sensitivities are swamped by the objective's
    # round-off at h = 1e-5, so use a larger step with Richardson extrapolation (O(h^4)).
    def central(e, step):
        return (float(f(rho + step * e)) - float(f(rho - step * e))) / (2 * step)

    for idx in [(0, 0), (problem.mesh.nely - 1, problem.mesh.nelx - 1), (2, 3)]:
        if not problem.design_mask[idx]:
            continue
        e = jnp.zeros(problem.mesh.shape).at[idx].set(1.0)
        fd = (4 * central(e, 1e-3) - central(e, 2e-3)) / 3
        np.testing.assert_allclose(g[idx], fd, rtol=1e-5, atol=1e-9 * np.abs(g).max())
    assert np.all(g[~problem.design_mask] == 0.0)


def test_compliance_sensitivity_matches_autodiff():
    problem = problems.mbb_beam(12, 4)
    rho = _random_field(problem, 3, low=0.0)
    c, dc = linear.compliance_and_sensitivity(problem, rho)
    c2, g = jax.value_and_grad(lambda r: linear.objective(problem, r))(rho)
    np.testing.assert_allclose(float(c), float(c2), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(dc), np.asarray(g), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("problem", SMALL, ids=lambda p: p.name)
def test_batch_equals_single(problem):
    rhos = jnp.stack([_random_field(problem, s) for s in range(3)])
    batched = jax.jit(jax.vmap(lambda r: linear.evaluate(problem, r)))(rhos)
    single = jax.jit(lambda r: linear.evaluate(problem, r))
    for i in range(3):
        one = single(rhos[i])
        for a, b in zip(batched, one, strict=True):
            np.testing.assert_allclose(np.asarray(a[i]), np.asarray(b), rtol=1e-13, atol=1e-15)
    chunked = jax.jit(lambda r: linear.objective_batch(problem, r, batch_size=2))(rhos)
    np.testing.assert_allclose(np.asarray(chunked), np.asarray(batched[0]), rtol=1e-11)


def test_void_designs_and_status_codes():
    mbb = problems.mbb_beam(8, 4)
    void, solid = jnp.zeros(mbb.mesh.shape), jnp.ones(mbb.mesh.shape)
    # Contrast 1e-9: a fully void design is just 1e9 times softer (exact solver).
    u_void, st = linear.solve(mbb, void)
    u_solid, _ = linear.solve(mbb, solid)
    assert int(st) == SolveStatus.OK
    np.testing.assert_allclose(np.asarray(u_void) * 1e-9, np.asarray(u_solid), rtol=1e-6)
    # E_min = 0: fully void (load on a dead node) and floating material fail with a code.
    hard = mbb.replace(material=Material(e_min=0.0))
    c, st, u = linear.evaluate(hard, void)
    assert int(st) == SolveStatus.NOT_POSITIVE_DEFINITE and float(c) == linear.FAILED_OBJECTIVE
    assert np.all(np.isfinite(np.asarray(u)))
    island = jnp.zeros(hard.mesh.shape).at[1:3, 3:6].set(1.0).at[3, 0].set(1.0)  # floats
    assert int(linear.solve(hard, island)[1]) == SolveStatus.NOT_POSITIVE_DEFINITE
    g = jax.grad(lambda r: linear.objective(hard, r))(island)
    assert np.all(np.isfinite(np.asarray(g)))
    # E_min = 0 with a connected solid design: dead nodes eliminated, matches E_min -> 0.
    c0, st0, _ = linear.evaluate(hard, solid.at[0, 4].set(0.0))
    c9 = linear.objective(mbb, solid.at[0, 4].set(0.0))
    assert int(st0) == SolveStatus.OK
    np.testing.assert_allclose(float(c0), float(c9), rtol=1e-6)
    # NaN densities give a failure code, not NaN.
    c, st, _ = linear.evaluate(mbb, solid.at[0, 0].set(jnp.nan))
    assert int(st) != SolveStatus.OK and np.isfinite(float(c))


def test_bad_density_shape_raises():
    with pytest.raises(ValueError, match="rho"):
        linear.solve(problems.mbb_beam(8, 4), jnp.ones((8, 4)))
