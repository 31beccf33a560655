"""Verification of the finite-strain elastic energy, Newton and quasi-static load stepping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from fem_jax.hyperelastic import ElasticTerm, project_psd
from fem_jax.materials import Material, neo_hookean_energy_density
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonConfig, NewtonStatus, newton_solve
from fem_jax.potential import IncrementalPotential, LoadTerm
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet
from fem_jax.solvers import solve_spd as SOLVE


def cook_mesh(n):
    mesh = StructuredMesh(n, n)
    xi, eta = mesh.coords[:, 0], mesh.coords[:, 1]
    return mesh, np.stack([48.0 * xi, 44.0 * xi + eta * (44.0 - 28.0 * xi)], axis=1)


# Tip (48, 60) vertical displacement (mm) of two independent Q4 / 2x2-Gauss codes (issue text).
COOK_REFERENCE = {8: 13.0694, 16: 13.5770}


@pytest.mark.parametrize("n", [8, 16])
def test_cook_membrane_matches_reference(n):
    mesh, coords = cook_mesh(n)
    mu, nu = 0.4225, 0.3
    material = Material(E=2 * mu * (1 + nu), nu=nu, thickness=1.0)
    right = mesh.edge_nodes("right")
    f = np.zeros(mesh.n_dofs)
    w = np.full(len(right), 1.0 / n)  # consistent nodal loads of a uniform 1 N edge traction
    w[[0, -1]] *= 0.5
    f[2 * right + 1] = w
    n_steps = 2
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")], np.zeros((n_steps, 1, 2)))
    scene = Scene(mesh, dirichlet, pad, 1, material, loads=True, coords=coords,
                  newton=NewtonConfig(rtol=1e-10), linear_solve=SOLVE)
    loads = np.linspace(0.5, 1.0, n_steps)[:, None] * f[None]
    h = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape), path, loads)
    assert int(h.status) == NewtonStatus.CONVERGED
    tip = float(h.u[2 * mesh.node_id(n, n) + 1])
    assert abs(tip / COOK_REFERENCE[n] - 1.0) < 1e-4, tip
    # Equilibrium: the clamp carries the whole 1 N; a convex stored energy stays below f . u.
    np.testing.assert_allclose(h.reactions[-1, 0], [0.0, -1.0], atol=1e-8)
    assert 0 < float(h.strain_energy[-1]) < float(h.load_work[-1])


def top88_ke(E, nu):
    """Plane-stress stiffness of a unit square Q4 element (Andreassen et al. 2011, top88)."""
    k = np.array([1 / 2 - nu / 6, 1 / 8 + nu / 8, -1 / 4 - nu / 12, -1 / 8 + 3 * nu / 8,
                  -1 / 4 + nu / 12, -1 / 8 - nu / 8, nu / 6, 1 / 8 - 3 * nu / 8])
    idx = [[0, 1, 2, 3, 4, 5, 6, 7], [1, 0, 7, 6, 5, 4, 3, 2], [2, 7, 0, 5, 6, 3, 4, 1],
           [3, 6, 5, 0, 7, 2, 1, 4], [4, 5, 6, 7, 0, 1, 2, 3], [5, 4, 3, 2, 1, 0, 7, 6],
           [6, 3, 4, 1, 2, 7, 0, 5], [7, 2, 1, 4, 3, 6, 5, 0]]
    return E / (1 - nu ** 2) * k[np.array(idx)]


@pytest.mark.parametrize("plane", ["strain", "stress"])
def test_small_strain_limit_matches_linear_solver(plane):
    """A tiny load: Neo-Hookean Newton equals an independent scipy linear solve to 1e-6."""
    mesh = StructuredMesh.unit_elements(6, 3)
    E, nu = 1.5, 0.45
    material = Material(E=E, nu=nu, plane=plane, thickness=1.0)
    # top88's element is plane stress: plane strain is plane stress with E/(1-nu^2), nu/(1-nu).
    e_ps, nu_ps = (E, nu) if plane == "stress" else (E / (1 - nu ** 2), nu / (1 - nu))
    ke = top88_ke(e_ps, nu_ps)
    ed = mesh.element_dofs
    rows, cols = np.repeat(ed, 8, axis=1).ravel(), np.tile(ed, (1, 8)).ravel()
    K = scipy.sparse.csr_matrix((np.tile(ke.ravel(), mesh.n_elements), (rows, cols)))
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    f = np.zeros(mesh.n_dofs)
    f[mesh.dofs(mesh.edge_nodes("right"), "y")] = -1e-8
    f[mesh.dofs(mesh.edge_nodes("right"), "x")] = 2e-8
    free = ~fixed
    u_lin = np.zeros(mesh.n_dofs)
    u_lin[free] = scipy.sparse.linalg.spsolve(K[free][:, free].tocsc(), f[free])

    term = ElasticTerm.create(mesh, material)
    pot = IncrementalPotential((term, LoadTerm()))
    data = {"densities": jnp.ones(mesh.shape), "f_ext": jnp.asarray(f)}
    res = jax.jit(lambda d: newton_solve(pot, mesh, SOLVE, d, jnp.zeros(mesh.n_dofs),
                                         jnp.asarray(fixed), jnp.zeros(mesh.n_dofs),
                                         force_scale=np.linalg.norm(f)))(data)
    assert int(res.status) == NewtonStatus.CONVERGED
    rel = np.linalg.norm(np.asarray(res.u) - u_lin) / np.linalg.norm(u_lin)
    assert rel < 1e-6, rel
    # The element tangent at rest is exactly the linear stiffness (all element sizes: unit).
    k0 = np.asarray(term.element_hessians(jnp.zeros(mesh.n_dofs), data))
    np.testing.assert_allclose(k0[0], ke, rtol=1e-12, atol=1e-12 * np.abs(ke).max())


def test_plane_stress_condensation_against_scipy():
    """Plane-stress density equals min over F33 of the 3-D energy (scipy, independent)."""
    mu, kappa = 0.5, 3.0
    rng = np.random.default_rng(0)
    for _ in range(5):
        h = 0.4 * rng.standard_normal((2, 2))
        f = np.eye(2) + h
        j2, i1 = np.linalg.det(f), np.sum(f * f)

        def w3(f33, j2=j2, i1=i1):
            j = j2 * f33
            return kappa / 4 * (j * j - 1 - 2 * np.log(j)) + mu / 2 * (
                j ** (-2 / 3) * (i1 + f33 ** 2) - 3)

        best = scipy.optimize.minimize_scalar(w3, bounds=(1e-3, 10), method="bounded",
                                              options={"xatol": 1e-12})
        w = float(neo_hookean_energy_density(jnp.asarray(h), mu, kappa, "stress"))
        np.testing.assert_allclose(w, best.fun, rtol=1e-9)
        # The plane-stress stress is d W / d H of the condensed energy: check by finite difference.
        g = np.asarray(jax.grad(neo_hookean_energy_density)(jnp.asarray(h), mu, kappa, "stress"))
        e = np.zeros((2, 2))
        e[0, 1] = 1e-6
        fd = (float(neo_hookean_energy_density(jnp.asarray(h + e), mu, kappa, "stress"))
              - float(neo_hookean_energy_density(jnp.asarray(h - e), mu, kappa, "stress"))) / 2e-6
        np.testing.assert_allclose(g[0, 1], fd, rtol=1e-6)


@pytest.mark.parametrize("plane", ["strain", "stress"])
def test_objectivity_rigid_rotation(plane):
    """A rigid rotation of a stressed state leaves the energy unchanged; not so for linear."""
    mesh = StructuredMesh(5, 4, 10.0, 8.0)
    rho = jnp.asarray(np.random.default_rng(1).uniform(0.0, 1.0, mesh.shape))
    data = {"densities": rho}
    x = mesh.coords
    u = 0.3 * np.random.default_rng(2).standard_normal(mesh.n_dofs)
    c, s = np.cos(1.3), np.sin(1.3)
    rot = np.array([[c, -s], [s, c]])
    u_rot = ((x + u.reshape(-1, 2)) @ rot.T - x).reshape(-1)
    solid = {"densities": jnp.ones(mesh.shape)}
    nh = ElasticTerm.create(mesh, Material(plane=plane))
    e0, e1 = float(nh.energy(jnp.asarray(u), solid)), float(nh.energy(jnp.asarray(u_rot), solid))
    assert e0 > 0 and abs(e1 - e0) <= 1e-12 * e0
    lin = ElasticTerm.create(mesh, Material(model="linear", plane=plane))
    e_lin = float(lin.energy(jnp.asarray(u), solid))
    assert float(lin.energy(jnp.asarray(u_rot), solid)) > 2 * e_lin
    # Void blending keeps a linear part: objective only where gamma = 1 (solid elements).
    assert np.isfinite(float(nh.energy(jnp.asarray(u_rot), data)))


def test_project_psd_and_step_filter():
    """PSD projection clamps only negative eigenvalues; the step filter stops a step exactly
    where the Jacobian reaches ``j_min_ratio`` of its current value."""
    rng = np.random.default_rng(3)
    a = rng.standard_normal((5, 8, 8))
    sym = a + np.swapaxes(a, 1, 2)
    proj = np.asarray(project_psd(jnp.asarray(sym)))
    lam, vec = np.linalg.eigh(sym)
    np.testing.assert_allclose(proj, np.einsum("eik,ek,ejk->eij", vec, np.maximum(lam, 0), vec),
                               atol=1e-12)
    spd = np.einsum("eij,ekj->eik", a, a)
    np.testing.assert_allclose(np.asarray(project_psd(jnp.asarray(spd))), spd, atol=1e-12)

    mesh = StructuredMesh(1, 1, 1.0, 1.0)
    term = ElasticTerm.create(mesh, Material(thickness=1.0), j_min_ratio=0.1)
    data = {"densities": jnp.ones(mesh.shape)}
    du = np.zeros(mesh.n_dofs)
    du[[5, 7]] = -3.0  # squash the top nodes down by 3 element heights: J = 1 - 3 alpha
    alpha = float(term.max_step(jnp.zeros(mesh.n_dofs), jnp.asarray(du), data))
    np.testing.assert_allclose(alpha, 0.9 / 3.0, rtol=1e-12)
    assert np.isinf(float(term.energy(jnp.asarray(0.5 * du), data)))  # beyond: inverted
    assert float(term.max_step(jnp.zeros(mesh.n_dofs), jnp.asarray(-du), data)) == 1.0


@pytest.mark.parametrize("order", ["stress", "tangent"])
@pytest.mark.parametrize("scale", [1e-3, 0.1, 0.5, 1.0])
def test_closed_form_stress_and_tangent_match_autodiff(scale, order):
    """The plane-strain Neo-Hookean stress and tangent in closed form equal autodiff's first
    and second derivatives of the energy density, from small strain to large (and inverted
    points, where both are 0)."""
    from fem_jax.materials import neo_hookean_stress_plane_strain, neo_hookean_tangent_plane_strain

    m = Material(E=1.5, nu=0.45)
    h = jnp.asarray(scale * np.random.default_rng(7).standard_normal((200, 2, 2)))
    derivative, closed_form = {"stress": (jax.grad, neo_hookean_stress_plane_strain),
                               "tangent": (jax.hessian, neo_hookean_tangent_plane_strain)}[order]
    ref = jax.vmap(derivative(lambda x: neo_hookean_energy_density(x, m.mu, m.kappa)))(h)
    new = closed_form(h, m.mu, m.kappa)
    inverted = np.linalg.det(np.eye(2) + np.asarray(h)) <= 0
    assert (scale < 0.2) == (not inverted.any())
    np.testing.assert_array_equal(np.asarray(new)[inverted], 0.0)
    np.testing.assert_allclose(np.asarray(new)[~inverted], np.asarray(ref)[~inverted],
                               rtol=1e-12, atol=1e-12 * float(np.abs(ref).max()))


@pytest.mark.parametrize("plane", ["strain", "stress"])
def test_element_hessians_are_the_hessian_of_the_energy(plane):
    """Void, faint and solid elements at a large deformation: the element tangents (constant
    small-strain matrices plus the finite-strain correction) assemble to autodiff's Hessian."""
    mesh = StructuredMesh(6, 4, 6.0, 4.0)
    rng = np.random.default_rng(1)
    rho = rng.choice([0.0, 0.005, 0.011, 0.3, 1.0], size=mesh.shape)
    term = ElasticTerm.create(mesh, Material(E=1.5, nu=0.45, plane=plane))
    data = {"densities": jnp.asarray(rho)}
    u = jnp.asarray(0.05 * rng.standard_normal(mesh.n_dofs))
    ke = np.asarray(term.element_hessians(u, data))
    K = np.zeros((mesh.n_dofs, mesh.n_dofs))
    for e, d in enumerate(mesh.element_dofs):
        K[np.ix_(d, d)] += ke[e]
    # autodiff of the element energies: independent of the closed-form gradient and tangents
    ref = np.asarray(jax.hessian(lambda x: jnp.sum(term.element_energies(x, data)))(u))
    np.testing.assert_allclose(K, ref, rtol=0, atol=1e-11 * np.abs(ref).max())
    np.testing.assert_allclose(np.asarray(jax.hessian(term.energy)(u, data)), ref, rtol=0,
                               atol=1e-11 * np.abs(ref).max())


@pytest.mark.parametrize("plane, model, subset",
                         [("strain", "neo_hookean", False), ("strain", "neo_hookean", True),
                          ("stress", "neo_hookean", True), ("strain", "linear", False)])
@pytest.mark.parametrize("amplitude", [0.05, 0.4])
def test_gradient_is_the_derivative_of_the_energy(plane, model, subset, amplitude):
    """The energy's derivative in u is the closed-form ``gradient``, equal to autodiff of the
    element energies, on densities across the void threshold (0, just below and above 0.01,
    faint, solid), at a large deformation and at one with inverted Gauss points (amplitude
    0.4); its derivative in the densities and its Hessian-vector products are autodiff's."""
    mesh = StructuredMesh(8, 5, 8.0, 5.0)
    rng = np.random.default_rng(4)
    rho = rng.choice([0.0, 0.0099, 0.0101, 0.011, 0.3, 1.0], size=mesh.n_elements)
    inside = np.flatnonzero(rho > 0) if subset else None
    term = ElasticTerm.create(mesh, Material(E=1.5, nu=0.45, plane=plane, model=model),
                              material_elements=inside)
    r = jnp.asarray(rho.reshape(mesh.shape))
    u = jnp.asarray(amplitude * rng.standard_normal(mesh.n_dofs))
    v = jnp.asarray(rng.standard_normal(mesh.n_dofs))

    def reference(x, dens):
        return jnp.sum(term.element_energies(x, {"densities": dens}))

    g_ref = np.asarray(jax.grad(reference)(u, r))
    inverted = not np.isfinite(float(reference(u, r)))
    assert inverted == (amplitude > 0.2 and model == "neo_hookean")
    atol = 1e-12 * np.abs(g_ref).max()
    for g in (term.gradient(u, {"densities": r}), jax.grad(term.energy)(u, {"densities": r}),
              jax.jit(jax.value_and_grad(term.energy))(u, {"densities": r})[1]):
        assert np.all(np.isfinite(np.asarray(g)))
        np.testing.assert_allclose(np.asarray(g), g_ref, rtol=0, atol=atol)
    d_ref = np.asarray(jax.grad(reference, argnums=1)(u, r))
    d_new = np.asarray(jax.grad(lambda dens: term.energy(u, {"densities": dens}))(r))
    finite = np.isfinite(d_ref)  # an inverted element's energy is +inf, so is its derivative
    assert finite.all() != inverted
    np.testing.assert_array_equal(d_new[~finite], d_ref[~finite])
    np.testing.assert_allclose(d_new[finite], d_ref[finite], rtol=0,
                               atol=1e-12 * np.abs(d_ref[finite]).max())
    hv_ref = jax.jvp(lambda x: jax.grad(reference)(x, r), (u,), (v,))[1]
    hv_new = jax.jvp(lambda x: jax.grad(term.energy)(x, {"densities": r}), (u,), (v,))[1]
    np.testing.assert_allclose(np.asarray(hv_new), np.asarray(hv_ref), rtol=0,
                               atol=1e-11 * np.abs(np.asarray(hv_ref)).max())


@pytest.mark.parametrize("outside", [0.0, 0.0099])
def test_material_elements_leave_energy_gradient_tangent_and_step_filter_unchanged(outside):
    """The finite-strain part computed on the elements that may hold material alone gives the
    energy, its gradient, the element Hessians and the step filter of every element computed,
    when the elements outside are void (0 or just below the void threshold), at a large
    deformation with void, faint and solid elements inside."""
    mesh = StructuredMesh(8, 5, 8.0, 5.0)
    rng = np.random.default_rng(3)
    inside = np.flatnonzero(rng.uniform(size=mesh.n_elements) < 0.6)
    rho = np.full(mesh.n_elements, outside)
    rho[inside] = rng.choice([0.0, 0.005, 0.011, 0.3, 1.0], size=inside.size)
    material = Material(E=1.5, nu=0.45)
    every = ElasticTerm.create(mesh, material)
    some = ElasticTerm.create(mesh, material, material_elements=inside[::-1])
    data = {"densities": jnp.asarray(rho.reshape(mesh.shape))}
    u = jnp.asarray(0.05 * rng.standard_normal(mesh.n_dofs))
    du = jnp.asarray(0.5 * rng.standard_normal(mesh.n_dofs))
    assert bool(some.admits(data)) and bool(every.admits(data))
    e_all, g_all = jax.value_and_grad(every.energy)(u, data)
    e_some, g_some = jax.value_and_grad(some.energy)(u, data)
    np.testing.assert_allclose(e_some, e_all, rtol=1e-13)
    np.testing.assert_allclose(some.element_energies(u, data), every.element_energies(u, data),
                               rtol=1e-12, atol=1e-15 * float(e_all))
    np.testing.assert_allclose(g_some, g_all, rtol=0, atol=1e-13 * np.abs(g_all).max())
    np.testing.assert_allclose(some.element_hessians(u, data), every.element_hessians(u, data),
                               rtol=0, atol=1e-13 * np.abs(every.k_lin).max())
    alpha = every.max_step(u, du, data)
    assert 0 < float(alpha) < 1  # the filter is active on this step
    assert float(some.max_step(u, du, data)) == float(alpha)


@pytest.mark.parametrize("outside, admitted", [(0.0099, True), (0.0101, False), (1.0, False)])
def test_material_outside_the_material_elements_is_an_invalid_input(outside, admitted):
    """``admits`` is false as soon as an element outside is material (rho > 0.01), and the
    simulator then reports INVALID_INPUT for that design without simulating it."""
    mesh = StructuredMesh(6, 3, 6.0, 3.0)
    inside = np.arange(mesh.n_elements - 1)  # all but the last element
    rho = np.ones(mesh.shape)
    rho.flat[-1] = outside
    term = ElasticTerm.create(mesh, Material(), material_elements=inside)
    assert bool(term.admits({"densities": jnp.asarray(rho)})) == admitted
    left = np.flatnonzero(mesh.coords[:, 0] == 0.0)
    dirichlet, pad_of_dof, path = pad_dirichlet(mesh, [left], np.zeros((2, 1, 2)))
    scene = Scene(mesh, dirichlet, pad_of_dof, 1, Material(), loads=True,
                  material_elements=inside)
    load = np.zeros((2, mesh.n_dofs))
    load[:, 2 * int(np.argmax(mesh.coords[:, 0])) + 1] = [-0.01, -0.02]
    hist = jax.jit(make_simulator(scene))(jnp.asarray(rho), jnp.asarray(path), jnp.asarray(load))
    expected = NewtonStatus.CONVERGED if admitted else NewtonStatus.INVALID_INPUT
    assert int(hist.status) == expected
    with pytest.raises(ValueError, match="material_elements"):
        ElasticTerm.create(mesh, Material(), material_elements=[mesh.n_elements])
