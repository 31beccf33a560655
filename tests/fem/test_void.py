"""Void elements: densities at or below ``node_threshold`` are void (treated as ``rho = 0``), so a
faint element next to eliminated nodes is not a barrier.

The probe of the issue: a 30 x 12 unit-element cantilever, 3 solid rows at the top, clamped at
the left end of the strip, the right end of the strip (a rigid pad) pushed 8 mm down in 8 steps
(E = 1.5 MPa, nu = 0.45, plane strain, 1 mm thick). Faint elements sit in the rows just below
the strip, on the side the tip moves toward. Before the fix one element of 0.009 under the tip
gave a converged tip force of 27.5 N instead of 0.0754 N, two faint rows at 0.0095 30.6 N, and a
faint row at 0.0099 BUDGET_EXHAUSTED (docs/accuracy.md, "Void elements").
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.hyperelastic import ElasticTerm, VoidModel
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonStatus
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet

MESH = StructuredMesh.unit_elements(30, 12)
Y0 = MESH.nely - 3  # first solid row
MATERIAL = Material(E=1.5, nu=0.45, thickness=1.0)
THRESHOLD = VoidModel().node_threshold
# One faint row below the strip: values across (0, 0.05], around the threshold 0.01 in detail.
SWEEP = (0.001, 0.003, 0.005, 0.008, 0.009, 0.0095, 0.0099, 0.01, 0.0101, 0.011, 0.02, 0.05)


def _clean():
    rho = np.zeros(MESH.shape)
    rho[Y0:] = 1.0
    return rho


def _designs():
    """Names and densities ``[n, nely, nelx]``: the clean strip, the two probes, the sweep."""
    out = {"clean": _clean()}
    one = _clean()
    one[Y0 - 1, -1] = 0.009  # one faint element under the tip
    out["one_0.009"] = one
    two = _clean()
    two[Y0 - 2 : Y0, :] = 0.0095  # two faint rows along the whole strip
    out["two_rows_0.0095"] = two
    for r in SWEEP:
        row = _clean()
        row[Y0 - 1, :] = r
        out[f"row_{r}"] = row
    return list(out), np.stack(list(out.values()))


@pytest.fixture(scope="module")
def tip_push():
    """All designs in one vmapped batch (one compilation): tip force (N), status, iterations."""
    clamp = MESH.nodes_in_box(0, 0, Y0, MESH.nely)
    tip = MESH.nodes_in_box(MESH.width, MESH.width, Y0, MESH.nely)
    n_steps = 8
    tr = np.zeros((n_steps, 2, 2))
    tr[:, 1, 1] = -8.0 * np.arange(1, n_steps + 1) / n_steps
    dirichlet, pad, path = pad_dirichlet(MESH, [clamp, tip], tr)
    scene = Scene(MESH, dirichlet, pad, 2, MATERIAL)
    names, rho = _designs()
    hist = jax.jit(jax.vmap(make_simulator(scene), (0, None)))(jnp.asarray(rho),
                                                                jnp.asarray(path))
    force = -np.asarray(hist.reactions[:, -1, 1, 1])  # the pad pushes down: F > 0
    return {n: (force[i], int(hist.status[i]), np.asarray(hist.iterations[i]))
            for i, n in enumerate(names)}


def test_faint_element_under_tip_is_not_a_barrier(tip_push):
    """The probe: one 0.009 element under the tip and two rows of 0.0095 give the force of the
    clean design (measured: identical, 0.07536 N; before the fix 27.5 N and 30.6 N)."""
    f_clean, status, _ = tip_push["clean"]
    assert status == NewtonStatus.CONVERGED
    assert 0.05 < f_clean < 0.1  # bending plus the membrane force of the held pad: 0.0754 N
    for name in ("one_0.009", "two_rows_0.0095"):
        f, status, iters = tip_push[name]
        assert status == NewtonStatus.CONVERGED, name
        assert abs(f / f_clean - 1.0) < 0.02, (name, f, f_clean)
        # Below the threshold the design is the clean one: same answer, same Newton path.
        np.testing.assert_allclose(f, f_clean, rtol=1e-10)
        np.testing.assert_array_equal(iters, tip_push["clean"][2])


def test_faint_row_sweep_matches_clean_design(tip_push):
    """One faint row at 12 densities over (0, 0.05], either side of the threshold 0.01: every
    design converges with the clean design's force within 2% (measured: identical at and below
    0.01; +3e-7 at 0.0101, +5e-5 at 0.05, where the row is faint material with free nodes)."""
    f_clean = tip_push["clean"][0]
    for r in SWEEP:
        f, status, _ = tip_push[f"row_{r}"]
        assert status == NewtonStatus.CONVERGED, r
        assert abs(f / f_clean - 1.0) < 0.02, (r, f, f_clean)
        if r <= THRESHOLD:
            np.testing.assert_allclose(f, f_clean, rtol=1e-10, err_msg=str(r))


def test_void_rule_is_consistent():
    """``rho <= node_threshold`` is void everywhere: stiffness ``e_min``, ``gamma = 0``, the mass
    floor, eliminated nodes; a void element crushed far past ``J = 0`` keeps a finite linear
    energy and does not limit the step; the free-DOF tangent stays positive definite."""
    void = VoidModel()
    rho = jnp.array([0.0, 0.005, 0.0099, 0.01, 0.0101, 0.5, 1.0])
    s, g = np.asarray(void.stiffness(rho)), np.asarray(void.gamma(rho))
    np.testing.assert_array_equal(s[:4], void.e_min)
    np.testing.assert_array_equal(g[:4], 0.0)
    assert s[4] > 1e-6 and 0.4 < g[4] < 0.6 and abs(g[-1] - 1.0) < 1e-12 and s[-1] == 1.0
    assert np.all(np.diff(s) >= 0) and np.all(np.diff(g) >= 0)

    mesh = StructuredMesh.unit_elements(3, 2)
    term = ElasticTerm.create(mesh, MATERIAL)
    dens = np.zeros(mesh.shape)
    dens[1] = 1.0  # solid top row
    faint = dens.copy()
    faint[0, 2] = 0.009  # one faint element under it
    d0, d1 = {"densities": jnp.asarray(dens)}, {"densities": jnp.asarray(faint)}
    np.testing.assert_array_equal(term.active_dofs(d1), term.active_dofs(d0))
    assert not bool(term.active_dofs(d1)[2 * mesh.node_id(3, 0)])  # below the faint element
    np.testing.assert_array_equal(term.lumped_mass(d1), term.lumped_mass(d0))
    # Crush the faint element: its top nodes 3 mm down onto its held bottom nodes.
    u = np.zeros(mesh.n_dofs)
    u[2 * mesh.nodes_in_box(2, 3, 1, 2) + 1] = -3.0
    energies = jax.jit(term.element_energies)
    e1, e0 = energies(jnp.asarray(u), d1), energies(jnp.asarray(u), d0)
    np.testing.assert_array_equal(e1, e0)
    assert np.all(np.isfinite(np.asarray(e1))) and 0 < float(e1[2]) < 1e-6
    du = jnp.asarray(u)  # the step that crushes it: only the solid limits it
    max_step = jax.jit(term.max_step)
    assert float(max_step(jnp.zeros(mesh.n_dofs), du, d1)) == float(
        max_step(jnp.zeros(mesh.n_dofs), du, d0))
    # Tangent on the free DOFs (clamp the left edge): positive definite, void included.
    ke = np.asarray(jax.jit(term.element_hessians)(jnp.zeros(mesh.n_dofs), d1))
    k = np.zeros((mesh.n_dofs, mesh.n_dofs))
    for e, dofs in enumerate(mesh.element_dofs):
        k[np.ix_(dofs, dofs)] += ke[e]
    free = np.asarray(term.active_dofs(d1)).copy()
    free[mesh.dofs(mesh.edge_nodes("left"))] = False
    assert np.linalg.eigvalsh(k[np.ix_(free, free)]).min() > 1e-3
