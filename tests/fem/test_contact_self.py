"""Self-contact of the body: against ipc-toolkit, stacked blocks against one block, a slit
closing, the capacity count."""

import functools

import ipctk
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.contact import ContactModel, Wall, staircase_surface
from fem_jax.contact.self_contact import SelfContactTerm
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonStatus
from fem_jax.simulate import Scene, make_simulator

MAT = Material(E=1.5, nu=0.45, thickness=1.0)
FAR = (Wall((0.0, 1.0), -50.0),)  # an obstacle out of reach: the scenes below test the body


def _slit_block():
    """8x6 block of 1 mm elements with a one-element slit from x = 2 to the right edge at
    y in [2, 3]."""
    mesh = StructuredMesh(8, 6, 8.0, 6.0)
    rho = np.ones(mesh.shape)
    rho[2, 2:] = 0.0
    return mesh, rho


def _surface_data(mesh, rho, capacity, kappa=1.0):
    surf = staircase_surface(mesh, jnp.asarray(rho), capacity)
    return surf, {"contact": {"element": surf.element, "local": surf.local,
                              "length": surf.length, "mask": surf.mask,
                              "kappa": jnp.asarray(kappa)}}


def _assemble(mesh, hess):
    """Dense matrix of a :class:`CoupledHessian` on one body."""
    K = np.zeros((mesh.n_dofs, mesh.n_dofs))
    ed = np.asarray(mesh.element_dofs)
    el = np.asarray(hess.elements + hess.contact)
    for e in range(mesh.n_elements):
        K[np.ix_(ed[e], ed[e])] += el[e]
    for p, dofs in zip(np.asarray(hess.pairs), np.asarray(hess.pair_dofs), strict=True):
        np.add.at(K, (dofs[:, None], dofs[None, :]), p)
    return K


@functools.cache
def _closing_slit_term(capacity=64):
    """The slit block's self-contact term (dhat = 0.4 mm) and its jitted functions."""
    mesh, _ = _slit_block()
    model = ContactModel(FAR, dhat_rel=0.4, self_contact=True, self_capacity=capacity)
    term = SelfContactTerm.create(mesh, model, MAT)
    hessian = jax.jit(lambda x, d: term.element_hessians(x, d))
    return term, jax.jit(term.energy), jax.jit(jax.grad(term.energy)), hessian, jax.jit(
        term.overflow)


def _closing_slit(seed):
    """Displacements lowering the slit's upper face to 0.05-0.35 mm over its lower face."""
    mesh, _ = _slit_block()
    rng = np.random.default_rng(seed)
    xy = mesh.coords
    u = rng.normal(0.0, 0.02, mesh.n_dofs)
    upper = (xy[:, 1] >= 3.0) & (xy[:, 0] >= 3.0)
    u[1::2] -= np.where(upper, rng.uniform(0.65, 0.95, len(xy)), 0.0)
    return u


@pytest.mark.parametrize("seed", range(3))
def test_self_contact_matches_ipctk_area_weighted(seed):
    """The slit's upper face lowered to 0.05-0.35 mm over its lower face (dhat = 0.4 mm),
    nodes jittered: energy, gradient and the assembled (unprojected) Hessian are twice ipctk's
    area-weighted barrier potential on the body's boundary polyline."""
    mesh, rho = _slit_block()
    term, energy, grad, hessian, overflow = _closing_slit_term()
    surf, data = _surface_data(mesh, rho, 80, kappa=2.5)
    xy = mesh.coords
    u = _closing_slit(seed)
    m = int(surf.count)
    el = np.asarray(mesh.elements)[np.asarray(surf.element[:m])]
    loc = np.asarray(surf.local[:m])
    seg_nodes = np.stack([el[np.arange(m), loc[:, 0]], el[np.arange(m), loc[:, 1]]], 1)
    nodes = np.unique(seg_nodes)
    index = {n: i for i, n in enumerate(nodes)}
    V = xy[nodes] + u.reshape(-1, 2)[nodes]
    E = np.array([[index[a], index[b]] for a, b in seg_nodes], np.int64)
    cm = ipctk.CollisionMesh(xy[nodes], E)
    C = ipctk.NormalCollisions()
    C.use_area_weighting = True
    C.build(cm, V, term.dhat)
    assert len(C) >= 8  # the slit faces, and nothing of the outer boundary
    B = ipctk.BarrierPotential(term.dhat, 2.5)
    uj = jnp.asarray(u)
    np.testing.assert_allclose(float(energy(uj, data)), 2 * B(C, cm, V), rtol=1e-8)
    g = np.asarray(grad(uj, data)).reshape(-1, 2)
    g_ref = 2 * B.gradient(C, cm, V).reshape(-1, 2)
    np.testing.assert_allclose(g[nodes], g_ref, rtol=1e-8, atol=1e-8 * np.abs(g_ref).max())
    K = _assemble(mesh, hessian(uj, data))
    dofs = np.stack([2 * nodes, 2 * nodes + 1], 1).reshape(-1)
    H_ref = 2 * B.hessian(C, cm, V).toarray()
    np.testing.assert_allclose(K[np.ix_(dofs, dofs)], H_ref, rtol=1e-8,
                               atol=1e-8 * np.abs(H_ref).max())
    # The energy is the sum over all pairs: the candidate selection drops none.
    assert int(overflow(uj, data)) == 0
    assert int(term.active_pairs(uj, data["contact"])) >= 4


def test_self_pairs_beyond_capacity_are_counted():
    """The closing slit with room for two segment pairs: the overflow counts the rest (the
    simulator turns any into ``CAPACITY_EXCEEDED``, as for the soft object's pairs:
    ``tests/fem/test_contact_soft.py::test_pair_capacity_overflow_is_a_status``)."""
    mesh, rho = _slit_block()
    _, data = _surface_data(mesh, rho, 80)
    u = jnp.asarray(_closing_slit(0))
    full, small = _closing_slit_term()[0], _closing_slit_term(2)[0]
    n_near = int(full._near(u, data["contact"])[5])
    assert n_near > 2
    assert int(jax.jit(small.overflow)(u, data)) == n_near - 2
    assert int(jax.jit(full.overflow)(u, data)) == 0
    # The step filter halves a step whose swept pairs do not fit, a bounded number of times
    # (then 0): a step closing the slit returns, shorter than with room for every pair.
    du = np.zeros(mesh.n_dofs)
    du[1::2] = -0.5 * ((mesh.coords[:, 1] >= 3.0) & (mesh.coords[:, 0] >= 3.0))
    a_small = float(jax.jit(small.max_step)(u, jnp.asarray(du), data))
    a_full = float(jax.jit(full.max_step)(u, jnp.asarray(du), data))
    assert 0 <= a_small < a_full <= 1


def _rollers(mesh, top_dy):
    """Top edge lowered by ``top_dy [n_steps]`` (u_y only), bottom edge held in y, one node of
    each edge held in x: uniaxial compression, the sides free."""
    top, bottom = mesh.edge_nodes("top"), mesh.edge_nodes("bottom")
    dirichlet = np.zeros(mesh.n_dofs, bool)
    dirichlet[2 * top + 1] = dirichlet[2 * bottom + 1] = True
    dirichlet[2 * top[0]] = dirichlet[2 * bottom[0]] = True
    pad = np.full(mesh.n_dofs, -1)
    pad[2 * top + 1] = 0
    path = np.zeros((len(top_dy), mesh.n_dofs))
    path[:, 2 * top + 1] = -np.asarray(top_dy)[:, None]
    return dirichlet, pad, path


def _compress(mesh, rho, top_dy, **model):
    dirichlet, pad, path = _rollers(mesh, top_dy)
    contact = ContactModel(FAR, **model)
    sim = jax.jit(make_simulator(Scene(mesh, dirichlet, pad, 1, MAT, contact=contact)))
    h = sim(jnp.asarray(rho), jnp.asarray(path))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(h))
    return h


def test_stacked_blocks_carry_load_like_one_block():
    """Two 6x3 mm blocks, one on the other with a 1 mm gap (two separate bodies on one 6x7
    mesh), the upper one lowered 1.25 mm under rollers: no force until the gap closes, then
    the force-strain slope of one solid 6x7 mm block on the same scene at the same strains
    (frictionless interface, uniaxial stress) within 2 %; that block's small-strain stiffness
    is plane strain's ``E / (1 - nu^2) W / H`` within 3 %."""
    mesh = StructuredMesh(6, 7, 6.0, 7.0)
    dirichlet, pad, _ = _rollers(mesh, [0.0])
    contact = ContactModel(FAR, self_contact=True, dhat_rel=0.05)
    sim = jax.jit(make_simulator(Scene(mesh, dirichlet, pad, 1, MAT, contact=contact)))

    def compress(rho, dy):
        h = sim(jnp.asarray(rho), jnp.asarray(_rollers(mesh, dy)[2]))
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(h))
        assert int(h.status) == NewtonStatus.CONVERGED
        assert np.all(np.asarray(h.contact.min_distance) > 0)
        return h, -np.asarray(h.reactions)[:, 0, 1]  # the pad pushes down

    stacked = np.ones(mesh.shape)
    stacked[3, :] = 0.0
    dy = np.array([0.3, 0.6, 0.9, 1.05, 1.15, 1.25])
    h, force = compress(stacked, dy)
    assert np.all(np.asarray(h.contact.self_pairs)[3:] >= 6)  # the whole interface touches
    assert np.all(np.abs(force[:3]) < 1e-4)  # only the void row resists before closure
    # Strain of the blocks: compression (dy - 1 + interface gap) over the 6 mm of material.
    strain = (dy[3:] - 1.0 + np.asarray(h.contact.min_distance)[3:]) / 6.0
    dy1 = np.concatenate([[0.01, 0.02, 0.03], 7.0 * strain])  # the solid 7 mm block
    h1, force1 = compress(np.ones(mesh.shape), dy1)
    assert int(h1.contact.self_pairs[-1]) == 0
    np.testing.assert_allclose(np.diff(force[3:]) / np.diff(strain),
                               np.diff(force1[3:]) / np.diff(strain), rtol=0.02)
    # Small strain (0.14 %): linear plane strain; beyond, Neo-Hookean stiffens in compression.
    k_lin = MAT.E / (1 - MAT.nu ** 2) * 6.0 * MAT.thickness / 7.0
    assert force1[0] / dy1[0] == pytest.approx(k_lin, rel=0.03)


def test_slit_closing_does_not_interpenetrate():
    """The slit block pressed down 1.6 mm over 8 steps: with self-contact the slit closes and
    its faces never cross (positive distance at every step, pairs in contact at the end);
    without it, the upper face passes through the lower one."""
    mesh, rho = _slit_block()
    dy = np.linspace(0.2, 1.6, 8)
    h = _compress(mesh, rho, dy, self_contact=True)
    assert int(h.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(h.contact.min_distance) > 0)
    assert int(h.contact.self_pairs[-1]) >= 4
    xy = mesh.coords
    lower = (np.abs(xy[:, 1] - 2.0) < 1e-9) & (xy[:, 0] >= 3.0)
    upper = (np.abs(xy[:, 1] - 3.0) < 1e-9) & (xy[:, 0] >= 3.0)

    def gap(hist):
        y = xy[:, 1] + np.asarray(hist.u)[1::2]
        return y[upper] - y[lower]

    assert np.all(gap(h) > 0)
    off = _compress(mesh, rho, dy)
    assert int(off.status) == NewtonStatus.CONVERGED
    assert np.any(gap(off) < 0)


def test_crowded_broad_phase_is_an_overflow():
    """A perforated block (every other element of a 20x20 mesh a hole: ~400 segments) with one
    boundary node pulled 30 mm away: the broad-phase cells grow to that segment's box, far
    more than 64 segments share a neighbourhood, and the pairs that could not be offered are
    counted as overflow, with room for every pair found; the step filter then takes no step."""
    mesh = StructuredMesh(20, 20, 20.0, 20.0)
    rho = np.ones(mesh.shape)
    rho[1::2, 1::2] = 0.0
    model = ContactModel(FAR, self_contact=True, self_capacity=4096)
    term = SelfContactTerm.create(mesh, model, MAT)
    _, data = _surface_data(mesh, rho, 1200)
    u = np.zeros(mesh.n_dofs)
    u[2 * mesh.nearest_node((0.0, 20.0)) + 1] = 30.0  # a solid corner, pulled up
    u = jnp.asarray(u)
    _, _, _, _, _, found, excess = jax.jit(term._near)(u, data["contact"])
    assert int(found) < model.self_capacity and int(excess) > 0
    assert int(jax.jit(term.overflow)(u, data)) == int(excess)
    assert float(jax.jit(term.max_step)(u, jnp.ones(mesh.n_dofs) * 0.01, data)) == 0.0
    # At rest the same design fits: nothing near, nothing missed.
    assert int(jax.jit(term.overflow)(jnp.zeros(mesh.n_dofs), data)) == 0
