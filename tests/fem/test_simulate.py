"""Load stepping: elastica against Bisshopp & Drucker, Newmark energy conservation, inertia
against quasi-static loading, pad work against stored energy, input validation, adaptive
substeps (cut where Newton fails or the force history bends)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.hyperelastic import ElasticTerm
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonConfig, NewtonStatus
from fem_jax.simulate import AdaptiveSteps, Scene, make_simulator, pad_dirichlet

# Tip deflection v/L of the inextensible elastica under a dead end load (Bisshopp & Drucker
# 1945), alpha = P L^2 / (E I).
ELASTICA = {1.0: 0.30172, 2.0: 0.49346, 5.0: 0.71379, 10.0: 0.81061}


def _tip_load(mesh, total):
    """Consistent nodal loads of a uniform vertical traction on the right edge, ``[n_dofs]``."""
    right = mesh.edge_nodes("right")
    w = np.full(len(right), 1.0 / mesh.nely)
    w[[0, -1]] *= 0.5
    f = np.zeros(mesh.n_dofs)
    f[2 * right + 1] = total * w
    return f


def test_elastica_large_deflection_cantilever():
    """L/h = 50 plane-stress cantilever, 400 x 8 Q4: tip deflection within 1% of the elastica
    at alpha = 1, 2, 5, 10 (measured -0.62%, -0.42%, -0.15%, -0.03%: the Q4 error falls 4x
    per mesh halving, see docs/accuracy.md; L/h = 50 makes extensibility ~1e-4)."""
    L, h, E = 50.0, 1.0, 1.0
    mesh = StructuredMesh(400, 8, L, h)
    alphas = np.array(sorted(ELASTICA))
    lam = np.unique(np.concatenate([np.arange(1.0, 11.0), alphas]))
    f = _tip_load(mesh, -E * h ** 3 / 12 / L ** 2)  # alpha = 1 per unit of lam
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")],
                                         np.zeros((len(lam), 1, 2)))
    right = mesh.edge_nodes("right")
    scene = Scene(mesh, dirichlet, pad, 1, Material(E=E, nu=0.3, plane="stress", thickness=1.0),
                  loads=True, record_dofs=2 * right + 1)
    hist = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape), path, lam[:, None] * f)
    assert int(hist.status) == NewtonStatus.CONVERGED
    v = -np.asarray(hist.u_record).mean(axis=1) / L
    for a in alphas:
        k = int(np.argmin(np.abs(lam - a)))
        assert abs(v[k] / ELASTICA[a] - 1.0) < 1e-2, (a, v[k])
    # Equilibrium at the clamp: the reaction balances the applied load.
    np.testing.assert_allclose(hist.reactions[:, 0, 1], -lam * f.sum(), rtol=1e-8)


def _cantilever(nelx=20, nely=2, L=20.0, h=2.0):
    mesh = StructuredMesh(nelx, nely, L, h)
    material = Material(E=1.5, nu=0.45, thickness=1.0, density=1.1e-9)
    return mesh, material


def test_newmark_free_vibration_conserves_energy():
    """Average-acceleration Newmark conserves energy exactly for linear systems and to O(dt^2)
    for nonlinear ones: a large-amplitude free vibration (tip swing +-3.4 mm = 17% of L,
    Neo-Hookean) keeps E_kin + E_strain within 1% over 100 steps of 1/50 period (measured
    0.67%; 2.0% at 1/25 period, 0.03% at 1/100)."""
    mesh, material = _cantilever()
    n_steps, dt = 100, 5e-4
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")],
                                         np.zeros((n_steps, 1, 2)))
    x = mesh.coords[:, 0] / mesh.width
    v0 = np.zeros(mesh.n_dofs)
    v0[1::2] = 1.0e3 * x ** 2  # mm/s, zero at the clamp
    tip = mesh.edge_nodes("right")
    scene = Scene(mesh, dirichlet, pad, 1, material, inertia=True, dt=dt,
                  newton=NewtonConfig(rtol=1e-11), record_dofs=2 * tip + 1)
    hist = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape), path, v0=jnp.asarray(v0))
    assert int(hist.status) == NewtonStatus.CONVERGED
    mass = np.asarray(ElasticTerm.create(mesh, material).lumped_mass(
        {"densities": jnp.ones(mesh.shape)}))
    e0 = 0.5 * np.sum(mass * v0 ** 2)
    total = np.asarray(hist.kinetic_energy + hist.strain_energy)
    assert np.max(np.abs(total / e0 - 1.0)) < 1e-2
    # It really vibrated: energy moved between kinetic and strain, the tip swung both ways.
    assert np.asarray(hist.strain_energy).max() > 0.8 * e0
    tip_v = np.asarray(hist.u_record).mean(axis=1)
    assert tip_v.max() > 2.0 and tip_v.min() < -2.0


def test_slow_loading_inertia_matches_quasi_static():
    """A dead tip load raised smoothly over ~25 periods: Newmark and quasi-static stepping give
    the same deflection (within 1% of it; the residual vibration is O((T_1 / T_ramp)^2))."""
    mesh, material = _cantilever()
    n_steps, t_ramp = 60, 0.8
    t = np.arange(1, n_steps + 1) * t_ramp / n_steps
    ramp = 0.5 * (1.0 - np.cos(np.pi * np.minimum(t / t_ramp, 1.0)))
    f = _tip_load(mesh, 2e-3)
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")],
                                         np.zeros((n_steps, 1, 2)))
    tip = 2 * mesh.edge_nodes("right") + 1
    out = {}
    for inertia in (False, True):
        scene = Scene(mesh, dirichlet, pad, 1, material, inertia=inertia, loads=True,
                      dt=t_ramp / n_steps, record_dofs=tip)
        hist = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape), path, ramp[:, None] * f)
        assert int(hist.status) == NewtonStatus.CONVERGED
        out[inertia] = np.asarray(hist.u_record).mean(axis=1)
        if not inertia:
            assert np.all(np.asarray(hist.kinetic_energy) == 0)
    assert out[False][-1] > 1.0  # large deflection: ~1/4 of the length
    np.testing.assert_allclose(out[True][-1], out[False][-1], rtol=1e-2)


def test_pad_work_equals_stored_energy():
    """Quasi-static displacement control without loads: the work of the pads (trapezoid rule
    over 20 steps) equals the strain energy (conservative system; rule error O(1/n^2))."""
    mesh = StructuredMesh.unit_elements(16, 4)
    n_steps = 20
    s = np.linspace(0, 1, n_steps + 1)[1:]
    tr = np.zeros((n_steps, 2, 2))
    tr[:, 1] = np.stack([-3.0 * s, 4.0 * s], axis=1)
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left"),
                                                mesh.edge_nodes("right")], tr)
    scene = Scene(mesh, dirichlet, pad, 2, Material(E=1.0, nu=0.4, thickness=1.0))
    hist = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape), path)
    assert int(hist.status) == NewtonStatus.CONVERGED
    np.testing.assert_allclose(hist.pad_work, hist.strain_energy, rtol=5e-3)
    # Newton's third law: the two pads' forces balance (no other load on the body).
    np.testing.assert_allclose(hist.reactions[:, 0], -hist.reactions[:, 1],
                               atol=1e-9 * np.abs(hist.reactions).max())


def test_simulator_input_validation():
    mesh = StructuredMesh.unit_elements(4, 2)
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left")], np.zeros((3, 1, 2)))
    with pytest.raises(ValueError, match="translations"):
        pad_dirichlet(mesh, [mesh.edge_nodes("left")], np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="dt"):
        Scene(mesh, dirichlet, pad, 1, dt=0.0)
    with pytest.raises(ValueError, match="record_dofs"):
        Scene(mesh, dirichlet, pad, 1, record_dofs=np.array([mesh.n_dofs]))
    sim = make_simulator(Scene(mesh, dirichlet, pad, 1))
    with pytest.raises(ValueError, match="load_path"):
        sim(jnp.ones(mesh.shape), path, path)
    with pytest.raises(ValueError, match="densities"):
        sim(jnp.ones((3, 3)), path)
    # Densities outside [0, 1] are an invalid design: a status, not an exception.
    h = sim(jnp.full(mesh.shape, 2.0), path)
    assert int(h.status) == NewtonStatus.INVALID_INPUT and int(h.failed_step) == 0


def _stretch_scene(n_steps, newton, adaptive=None, stretch=(-3.0, 8.0)):
    """A 16 x 4 block, left edge held, right edge pulled to ``stretch`` (mm) in ``n_steps``."""
    mesh = StructuredMesh.unit_elements(16, 4)
    s = np.linspace(0, 1, n_steps + 1)[1:]
    tr = np.zeros((n_steps, 2, 2))
    tr[:, 1] = np.outer(s, stretch)
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("left"),
                                                mesh.edge_nodes("right")], tr)
    scene = Scene(mesh, dirichlet, pad, 2, Material(E=1.0, nu=0.4, thickness=1.0),
                  newton=newton, adaptive=adaptive)
    return mesh, scene, path


@pytest.mark.parametrize("extrapolate", [False, True])
def test_adaptive_steps_cut_where_newton_fails_and_reach_the_fine_solution(extrapolate):
    """A 50 % stretch in 2 steps with a 4-iteration Newton budget: uniform steps fail, adaptive
    substeps (cut where Newton fails) reach the end state of 32 uniform steps (the elastic
    end state does not depend on the path)."""
    tight = NewtonConfig(max_iters=4, rtol=1e-10)
    mesh, scene, path = _stretch_scene(2, tight)
    rho = jnp.ones(mesh.shape)
    coarse = jax.jit(make_simulator(scene))(rho, path)
    assert int(coarse.status) == NewtonStatus.BUDGET_EXHAUSTED
    _, fine_scene, fine_path = _stretch_scene(32, NewtonConfig(rtol=1e-10))
    fine = jax.jit(make_simulator(fine_scene))(rho, fine_path)
    assert int(fine.status) == NewtonStatus.CONVERGED
    _, ad_scene, _ = _stretch_scene(2, tight, AdaptiveSteps(levels=5, rtol=1e9,
                                                             rows_per_step=16))
    ad_scene = dataclasses.replace(ad_scene, extrapolate=extrapolate)
    h = jax.jit(make_simulator(ad_scene))(rho, path)
    assert int(h.status) == NewtonStatus.CONVERGED and int(h.failed_step) == -1
    assert not bool(h.refine_denied)
    n = int(h.n_rows)
    t = np.asarray(h.t)
    assert 2 < n <= 32 and np.all(np.diff(t[:n]) > 0) and t[n - 1] == 2.0 and 1.0 in t[:n]
    np.testing.assert_allclose(h.u, fine.u, atol=1e-8 * np.abs(fine.u).max())
    np.testing.assert_allclose(h.strain_energy[n - 1], fine.strain_energy[-1], rtol=1e-9)
    # Rows past n_rows repeat the last one, with no iterations (sums stay true); the
    # iterations of the rejected attempts are counted in the rows that follow them.
    np.testing.assert_array_equal(t[n:], 2.0)
    r = np.asarray(h.reactions)
    np.testing.assert_array_equal(r[n:], np.broadcast_to(r[n - 1], r[n:].shape))
    assert np.all(np.asarray(h.iterations)[n:] == 0)
    assert int(np.sum(h.iterations)) > 4 * n // 2


def test_adaptive_steps_without_cuts_equal_uniform_steps_bit_for_bit():
    """A walk that may not cut (no levels, or no rows to spare) takes the path's own steps: the
    same states as the scan, bit for bit."""
    mesh, scene, path = _stretch_scene(6, NewtonConfig(rtol=1e-10))
    rho = jnp.ones(mesh.shape)
    uniform = jax.jit(make_simulator(scene))(rho, path)
    for levels, rows in ((0, 3), (3, 1)):
        ad = dataclasses.replace(scene, adaptive=AdaptiveSteps(levels, 0.05, rows))
        h = jax.jit(make_simulator(ad))(rho, path)
        assert int(h.n_rows) == 6
        for a, b in ((h.u, uniform.u), (h.reactions[:6], uniform.reactions),
                     (h.strain_energy[:6], uniform.strain_energy), (h.t[:6], uniform.t)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_adaptive_rtol_sweep_refines_a_curved_force_history():
    """The force criterion: a tighter rtol cuts more substeps, and the pads' work (trapezoid
    over the substeps) approaches the strain energy; with one row per step nothing can be cut
    and the walk says so when it wanted to."""
    mesh, scene, path = _stretch_scene(2, NewtonConfig(rtol=1e-10), stretch=(0.0, 12.0))
    rho = jnp.ones(mesh.shape)
    rows, errors = [], []
    for rtol in (1.0, 0.1, 0.02, 0.005):
        ad = dataclasses.replace(scene, adaptive=AdaptiveSteps(6, rtol, 64))
        h = jax.jit(make_simulator(ad))(rho, path)
        n = int(h.n_rows)
        assert int(h.status) == NewtonStatus.CONVERGED and not bool(h.refine_denied)
        rows.append(n)
        errors.append(abs(float(h.pad_work[n - 1]) / float(h.strain_energy[n - 1]) - 1.0))
    assert rows == sorted(rows) and rows[-1] > rows[0]
    assert errors[-1] < errors[0] and errors[-1] < 1e-3
    capped = dataclasses.replace(scene, adaptive=AdaptiveSteps(6, 0.005, 1))
    h = jax.jit(make_simulator(capped))(rho, path)
    assert int(h.n_rows) == 2 and bool(h.refine_denied)
    assert int(h.status) == NewtonStatus.CONVERGED


def test_adaptive_steps_validation():
    mesh, scene, _ = _stretch_scene(2, NewtonConfig())
    for bad in ({"levels": -1}, {"levels": 1.5}, {"rtol": 0.0}, {"rows_per_step": 0},
                {"cut_iters": 0}):
        with pytest.raises(ValueError, match="AdaptiveSteps"):
            AdaptiveSteps(**bad)
    with pytest.raises(ValueError, match="quasi-static"):
        dataclasses.replace(scene, adaptive=AdaptiveSteps(), inertia=True,
                            material=Material(density=1e-9))
    with pytest.raises(ValueError, match="adaptive"):
        dataclasses.replace(scene, adaptive=3)
    with pytest.raises(ValueError, match="extrapolate is quasi-static"):
        dataclasses.replace(scene, extrapolate=True, inertia=True,
                            material=Material(density=1e-9))
