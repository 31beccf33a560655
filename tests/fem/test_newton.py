"""Newton on the incremental potential: result codes, batch isolation and the hard cases
(mostly void designs, one-element-thick beams, islands, buckling, large rotation, thin edges)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.hyperelastic import ElasticTerm
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonConfig, NewtonStatus, newton_solve
from fem_jax.potential import IncrementalPotential, LoadTerm
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet
from fem_jax.solvers import solve_spd

MESH = StructuredMesh.unit_elements(30, 20)  # 1 mm elements, 600 elements


def _designs():
    """Hard designs on MESH, ``[n, nely, nelx]``, and their names."""
    ny, nx = MESH.shape
    mid = ny // 2
    out = {}
    out["solid"] = np.ones((ny, nx))
    beam = np.zeros((ny, nx))
    beam[mid, :] = 1.0  # one element thick, 30 of 600 elements: 95% void
    out["thin_beam"] = beam
    island = beam.copy()
    island[1:4, 10:14] = 1.0  # a block touching neither the beam nor a pad
    out["island"] = island
    faint = np.zeros((ny, nx))
    faint[mid, :] = 0.03  # a near-zero-thickness edge: just above the node threshold
    out["faint_edge"] = faint
    graded = np.zeros((ny, nx))
    graded[mid - 1 : mid + 2, :] = np.array([0.02, 1.0, 0.02])[:, None]  # smeared edge
    out["smeared_beam"] = graded
    out["void"] = np.zeros((ny, nx))
    return list(out), np.stack(list(out.values()))


def _pads():
    """Left pad (clamp) and right pad: the middle third of each end edge."""
    ny = MESH.nely
    left = MESH.nodes_in_box(0, 0, ny / 3, 2 * ny / 3)
    right = MESH.nodes_in_box(MESH.width, MESH.width, ny / 3, 2 * ny / 3)
    return [left, right]


def _min_solid_j(term, u, rho):
    """Smallest ``det F`` at Gauss points of elements with the full finite-strain energy."""
    h, _, gamma = term._gauss_state(jnp.asarray(u), {"densities": jnp.asarray(rho)})
    f = np.asarray(h) + np.eye(2)
    j = f[..., 0, 0] * f[..., 1, 1] - f[..., 0, 1] * f[..., 1, 0]
    solid = np.asarray(gamma) > 0.5
    return j[solid].min() if solid.any() else 1.0


def _compressed_batch():
    """All hard designs in one vmapped batch: the right pad pushes 12 mm (40% of the length:
    far past Euler buckling of the thin beams, strain ~1.3e-3) with a 0.3 mm lateral nudge."""
    names, rho = _designs()
    rho = np.concatenate([rho, np.full((1,) + MESH.shape, np.nan)])  # invalid input last
    names.append("nan")
    n_steps = 8
    s = np.linspace(0, 1, n_steps + 1)[1:]
    tr = np.zeros((n_steps, 2, 2))
    tr[:, 1, 0] = -12.0 * s
    tr[:, 1, 1] = 0.3 * np.sin(np.pi * s)
    dirichlet, pad, path = pad_dirichlet(MESH, _pads(), tr)
    scene = Scene(MESH, dirichlet, pad, 2, Material(E=1.0, nu=0.45, thickness=1.0),
                  newton=NewtonConfig(max_iters=40))
    sim = jax.jit(jax.vmap(make_simulator(scene), in_axes=(0, None)))
    return names, rho, scene, path, sim(jnp.asarray(rho), jnp.asarray(path))


@pytest.fixture(scope="module")
def compressed_batch():
    return _compressed_batch()


def test_hard_cases_finish_with_status_and_finite_numbers(compressed_batch):
    names, rho, scene, _, h = compressed_batch
    status = dict(zip(names, np.asarray(h.status), strict=True))
    for leaf in jax.tree_util.tree_leaves(h):
        assert np.all(np.isfinite(np.asarray(leaf))), "non-finite output"
    assert status.pop("nan") == NewtonStatus.INVALID_INPUT
    assert all(s == NewtonStatus.CONVERGED for s in status.values()), status
    term = ElasticTerm.create(MESH, scene.material)
    for k, name in enumerate(names[:-1]):
        assert _min_solid_j(term, h.u[k], rho[k]) > 0, name  # no solid element inverted
    # The thin beam buckled: its middle moved sideways by much more than the 0.3 mm nudge.
    mid = MESH.node_id(MESH.nelx // 2, MESH.nely // 2)
    assert abs(float(h.u[names.index("thin_beam"), 2 * mid + 1])) > 3.0
    # The island carries no load: it stays (nearly) where it was and unstrained.
    isl = MESH.node_id(12, 2)
    assert np.abs(np.asarray(h.u[names.index("island"), 2 * isl : 2 * isl + 2])).max() < 1e-3
    # The solid block needs far more force than the beam; an all-void design only feels the
    # void floor (e_min = 1e-9 of E over the 12 mm pad stroke: ~1e-7 N, vs ~2e-2 N).
    fx = np.abs(np.asarray(h.reactions[:, -1, 1, 0]))
    i = {n: names.index(n) for n in names}
    assert fx[i["solid"]] > 10 * fx[i["thin_beam"]] > 0
    assert fx[i["void"]] < 1e-4 * fx[i["thin_beam"]]


def test_batch_member_equals_its_single_solve(compressed_batch):
    """One design's result does not depend on the others in the batch (no poisoning)."""
    names, rho, scene, path, h = compressed_batch
    sim = jax.jit(make_simulator(scene))
    k = names.index("island")
    single = sim(jnp.asarray(rho[k]), jnp.asarray(path))
    np.testing.assert_allclose(single.u, h.u[k], rtol=0, atol=1e-9)
    assert int(single.status) == int(h.status[k])


def test_large_rotation_of_a_slender_arm():
    """A 1 x 24 mm arm clamped in a pad that turns by 135 degrees while a dead tip load bends
    it: Newton follows the rotation; the strain energy is that of the bending alone."""
    mesh = StructuredMesh(48, 2, 24.0, 1.0)
    material = Material(E=1.0, nu=0.3, plane="stress", thickness=1.0)
    pad = mesh.nodes_in_box(0, 1.0, 0, 1.0)
    n_steps = 16
    theta = np.linspace(0, 0.75 * np.pi, n_steps + 1)[1:]
    x = mesh.coords[pad] - np.array([0.0, 0.5])
    dirichlet = np.zeros(mesh.n_dofs, bool)
    dirichlet[mesh.dofs(pad)] = True
    path = np.zeros((n_steps, mesh.n_dofs))
    for k, t in enumerate(theta):
        rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        path[k, mesh.dofs(pad)] = (x @ rot.T - x).reshape(-1)
    pad_of = np.where(dirichlet, 0, -1)
    tip = mesh.edge_nodes("right")
    f = np.zeros(mesh.n_dofs)
    f[2 * tip + 1] = -1e-4 / len(tip)  # alpha = P L^2 / EI = 0.69 when the arm is horizontal
    scene = Scene(mesh, dirichlet, pad_of, 1, material, loads=True, record_dofs=mesh.dofs(tip))
    sim = jax.jit(make_simulator(scene))
    h = sim(jnp.ones(mesh.shape), jnp.asarray(path), jnp.asarray(np.tile(f, (n_steps, 1))))
    assert int(h.status) == NewtonStatus.CONVERGED
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(h))
    # Tip chord direction after the last step has turned past 90 degrees.
    tip_xy = mesh.coords[tip].mean(0) + np.asarray(h.u_record[-1]).reshape(-1, 2).mean(0)
    chord = tip_xy - np.array([0.0, 0.5])
    assert np.degrees(np.arctan2(chord[1], chord[0])) > 90.0
    # Energy: a linear-elastic rotation would store ~E A L (1 - cos)^2 ~ 1e2 N mm; the
    # Neo-Hookean arm stores only bending energy, below the load's potential P L.
    assert 0 < float(h.strain_energy[-1]) < 1e-4 * 24.0


def _small_problem():
    mesh = StructuredMesh(8, 2, 16.0, 1.0)
    term = ElasticTerm.create(mesh, Material(E=1.0, nu=0.3, thickness=1.0))
    pot = IncrementalPotential((term, LoadTerm()))
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"))] = True
    f = np.zeros(mesh.n_dofs)
    f[2 * mesh.edge_nodes("right") + 1] = -2e-3  # alpha ~ 12: large deflection
    return mesh, pot, jnp.asarray(fixed), jnp.asarray(f)


def test_result_codes_per_design_under_vmap():
    """Converged / budget exhausted / invalid input side by side in one batch."""
    mesh, pot, fixed, f = _small_problem()

    def solve(scale, u0, max_iters):
        data = {"densities": jnp.ones(mesh.shape), "f_ext": scale * f}
        return newton_solve(pot, mesh, solve_spd, data, u0, fixed, jnp.zeros(mesh.n_dofs),
                            NewtonConfig(max_iters=max_iters), force_scale=jnp.linalg.norm(f))

    u0 = jnp.zeros((3, mesh.n_dofs)).at[2, 5].set(jnp.nan)
    scale = jnp.array([1.0, 1.0, 1.0])
    full = jax.jit(jax.vmap(lambda s, u: solve(s, u, 60)))(scale, u0)
    assert list(np.asarray(full.status)) == [NewtonStatus.CONVERGED] * 2 + [
        NewtonStatus.INVALID_INPUT]
    assert np.all(np.isfinite(np.asarray(full.u)))
    short = jax.jit(lambda: solve(1.0, jnp.zeros(mesh.n_dofs), 2))()
    assert int(short.status) == NewtonStatus.BUDGET_EXHAUSTED
    assert int(short.iterations) == 2 and np.all(np.isfinite(np.asarray(short.u)))
    # Converged means the scaled gradient test holds, and Newton got there quickly.
    data = {"densities": jnp.ones(mesh.shape), "f_ext": f}
    g = np.asarray(pot.gradient(full.u[0], data))
    scale = np.linalg.norm(g[np.asarray(fixed)]) + np.linalg.norm(f)  # reactions + load
    assert float(full.grad_norm[0]) <= 1e-8 * scale
    assert int(full.iterations[0]) < 30
    # The projected (PSD) tangent reaches the same equilibrium, with more iterations.
    proj = jax.jit(lambda: newton_solve(
        pot, mesh, solve_spd, data, jnp.zeros(mesh.n_dofs), fixed, jnp.zeros(mesh.n_dofs),
        NewtonConfig(hessian="projected", max_iters=200), force_scale=jnp.linalg.norm(f)))()
    assert int(proj.status) == NewtonStatus.CONVERGED
    np.testing.assert_allclose(proj.u, full.u[0], atol=1e-6 * float(jnp.abs(full.u[0]).max()))


def test_backtracking_solve_returns_the_gradient_at_its_solution():
    """The cantilever's large deflection in one load step from rest: the full Newton step
    overshoots, so the line search backtracks (halvings > 0). The result carries the energy's
    gradient at its solution: autodiff's, zero on the free DOFs to the tolerance, and on the
    clamped edge the reaction that balances the load (global equilibrium)."""
    mesh, pot, fixed, f = _small_problem()
    data = {"densities": jnp.ones(mesh.shape), "f_ext": f}
    res = jax.jit(lambda: newton_solve(pot, mesh, solve_spd, data, jnp.zeros(mesh.n_dofs),
                                       fixed, jnp.zeros(mesh.n_dofs), NewtonConfig(max_iters=60),
                                       force_scale=jnp.linalg.norm(f)))()
    assert int(res.status) == NewtonStatus.CONVERGED and int(res.halvings) > 0
    g = np.asarray(res.gradient)
    np.testing.assert_allclose(g, np.asarray(jax.grad(pot.energy)(res.u, data)), rtol=0,
                               atol=1e-12 * np.abs(g).max())
    free = ~np.asarray(fixed)
    assert np.linalg.norm(g[free]) == pytest.approx(float(res.grad_norm), rel=1e-12)
    assert np.linalg.norm(g[free]) < 1e-6 * np.linalg.norm(f)
    reaction = g[~free].reshape(-1, 2).sum(axis=0)  # the clamp's force on the body (N)
    load = np.asarray(f).reshape(-1, 2).sum(axis=0)
    np.testing.assert_allclose(reaction, -load, rtol=0, atol=1e-6 * np.abs(load).max())


def test_line_search_failure_is_reported():
    """An energy with no descent along any admissible step (a Newton direction pointing into
    +inf everywhere) ends as LINE_SEARCH_FAILED with the start state, not NaN."""
    mesh, pot, fixed, f = _small_problem()

    class Wall:
        """``+inf`` for any displacement away from the start: nothing is admissible."""

        def energy(self, u, data):
            return jnp.where(jnp.any(u != 0), jnp.inf, 0.0)

    bad = IncrementalPotential(pot.terms + (Wall(),))
    data = {"densities": jnp.ones(mesh.shape), "f_ext": f}
    res = jax.jit(lambda: newton_solve(bad, mesh, solve_spd, data, jnp.zeros(mesh.n_dofs),
                                       fixed, jnp.zeros(mesh.n_dofs),
                                       NewtonConfig(max_halvings=5)))()
    assert int(res.status) == NewtonStatus.LINE_SEARCH_FAILED
    assert np.all(np.asarray(res.u) == 0) and np.isfinite(float(res.energy))


def test_config_validation():
    with pytest.raises(ValueError, match="max_iters"):
        NewtonConfig(max_iters=0)
    with pytest.raises(ValueError, match="hessian"):
        NewtonConfig(hessian="bfgs")
    with pytest.raises(ValueError, match="rtol"):
        NewtonConfig(rtol=0.0, atol=0.0)
