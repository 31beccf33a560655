"""Contact primitives and the contact term against ipc-toolkit (``ipctk``, test-only).

ipctk in 2D (defaults) sums ``kappa b(d^2, dhat^2)`` over every (vertex, edge not holding it)
pair with the clamped segment parameter; with ``use_area_weighting`` each pair carries half
the vertex's area ``A(v) = sum of incident rest lengths / 2``, and its improved max
approximator subtracts the vertex-vertex duplicates (Convergent IPC). That is our polygon's
barrier where every weight's projection on the contact tangent (``facing``) is set to 1.
"""

import ipctk
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.contact import (
    ContactModel,
    ContactTerm,
    Polygon,
    barrier,
    friction_f0,
    obstacles,
    point_segment_sq_distance,
    staircase_surface,
)
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh


def _plain_sum(x, edges, dhat, kappa):
    """``kappa sum b(d^2, dhat^2)`` over all (vertex, edge not holding it) pairs, ``x [n, 2]``."""
    pairs = [(v, a, b) for v in range(x.shape[0]) for a, b in edges if v not in (a, b)]
    v, a, b = (jnp.asarray(c) for c in zip(*pairs, strict=True))

    def energy(xf):
        xx = xf.reshape(-1, 2)
        d2 = jax.vmap(point_segment_sq_distance)(xx[v], xx[a], xx[b])
        return kappa * jnp.sum(barrier(d2, dhat ** 2))

    return energy


def _ipctk_all(V, E, dhat, kappa, area=False):
    mesh = ipctk.CollisionMesh(V, E)
    C = ipctk.NormalCollisions()
    C.use_area_weighting = area
    C.build(mesh, V, dhat)
    B = ipctk.BarrierPotential(dhat, kappa)
    return mesh, C, B, B(C, mesh, V), B.gradient(C, mesh, V), B.hessian(C, mesh, V).toarray()


@pytest.mark.parametrize("seed", range(6))
def test_barrier_energy_gradient_hessian_match_ipctk(seed):
    """Random polylines (points near dhat, near corners): value, gradient and Hessian of the
    plain pair sum built from our barrier and distance agree with ipctk to 1e-8 relative."""
    rng = np.random.default_rng(seed)
    n = 8
    V = np.cumsum(rng.normal(0.0, 0.3, (n, 2)), axis=0)
    E = np.array([[i, i + 1] for i in range(n - 1)] + [[n - 1, 0]] * (seed % 2), np.int64)
    # dhat between the 30th and 60th percentile of the pair distances: many active pairs,
    # some just inside dhat, some at corners (clamped parameter).
    energy = _plain_sum(V, [tuple(e) for e in E], 1.0, 1.0)
    pairs_d = [np.sqrt(float(point_segment_sq_distance(jnp.asarray(V[v]), jnp.asarray(V[a]),
                                                       jnp.asarray(V[b]))))
               for v in range(n) for a, b in E if v not in (a, b)]
    dhat = float(np.quantile(pairs_d, 0.3 + 0.05 * seed))
    kappa = 3.7
    _, C, _, val, grad, hess = _ipctk_all(V, E, dhat, kappa)
    assert len(C) > 0
    energy = _plain_sum(V, [tuple(e) for e in E], dhat, kappa)
    xf = jnp.asarray(V.reshape(-1))
    np.testing.assert_allclose(float(jax.jit(energy)(xf)), val, rtol=1e-8)
    g = np.asarray(jax.jit(jax.grad(energy))(xf))
    np.testing.assert_allclose(g, grad, rtol=1e-8, atol=1e-8 * np.abs(grad).max())
    h = np.asarray(jax.jit(jax.hessian(energy))(xf))
    np.testing.assert_allclose(h, hess, rtol=1e-8, atol=1e-8 * np.abs(hess).max())


def _block_against_polygon(seed):
    """A 6x3 block of 1 mm elements, displaced a little, under a polygon within dhat of it."""
    mesh = StructuredMesh(6, 3, 6.0, 3.0)
    model = ContactModel((Polygon(np.array([[1.3, 3.35], [4.1, 3.2], [5.2, 4.6], [2.0, 5.1]]),
                                  mu=0.5),), dhat_rel=0.4, capacity=40)
    term = ContactTerm.create(mesh, model, Material(thickness=1.0))
    surf = staircase_surface(mesh, jnp.ones(mesh.shape), 40)
    rng = np.random.default_rng(seed)
    u = rng.normal(0.0, 0.05, mesh.n_dofs)
    u[1::2] += 0.1 * (mesh.coords[:, 1] / 3.0)  # the top rises towards the polygon
    c = {"element": surf.element, "local": surf.local, "length": surf.length, "mask": surf.mask,
         "kappa": jnp.asarray(2.5), "lam": jnp.zeros((40, term.n_pairs)),
         "beta": jnp.zeros((40, term.n_pairs)), "tangent": jnp.zeros((40, term.n_pairs, 2)),
         "u_ref": jnp.zeros(mesh.n_dofs)}
    # ipctk mesh: the boundary nodes and segments, then the polygon.
    m = int(surf.count)
    el = np.asarray(mesh.elements)[np.asarray(surf.element[:m])]
    loc = np.asarray(surf.local[:m])
    seg_nodes = np.stack([el[np.arange(m), loc[:, 0]], el[np.arange(m), loc[:, 1]]], 1)
    nodes = np.unique(seg_nodes)
    index = {n: i for i, n in enumerate(nodes)}
    poly = model.obstacles[0].vertices
    k = len(nodes)
    V = np.concatenate([mesh.coords[nodes] + u.reshape(-1, 2)[nodes], poly])
    V_rest = np.concatenate([mesh.coords[nodes], poly])
    E = np.array([[index[a], index[b]] for a, b in seg_nodes]
                 + [[k + i, k + (i + 1) % len(poly)] for i in range(len(poly))], np.int64)
    return mesh, term, c, u, nodes, V, V_rest, E


def _dense(mesh, ke):
    K = np.zeros((mesh.n_dofs, mesh.n_dofs))
    ed = np.asarray(mesh.element_dofs)
    for e in range(mesh.n_elements):
        K[np.ix_(ed[e], ed[e])] += ke[e]
    return K


@pytest.mark.parametrize("seed", range(3))
def test_contact_term_matches_ipctk_convergent(seed, monkeypatch):
    """The term itself (staircase boundary of a block, polygon obstacle), every weight's
    projection on the contact tangent set to 1: energy, gradient and assembled element
    Hessians equal ipctk's area-weighted potential with the improved max approximator."""
    monkeypatch.setattr(obstacles, "facing", lambda e, normal: jnp.ones((), e.dtype))
    mesh, term, c, u, nodes, V, V_rest, E = _block_against_polygon(seed)
    kappa, dhat = 2.5, term.dhat
    cm = ipctk.CollisionMesh(V_rest, E)
    C = ipctk.NormalCollisions()
    C.use_area_weighting = True
    C.collision_set_type = ipctk.NormalCollisions.CollisionSetType.IMPROVED_MAX_APPROX
    C.build(cm, V, dhat)
    assert len(C) >= 3  # real contact, and no self pair of the block or polygon within dhat
    assert len(C.vv_collisions) > 0  # duplicates subtracted
    B = ipctk.BarrierPotential(dhat, kappa)
    data = {"contact": c}
    uj = jnp.asarray(u)
    np.testing.assert_allclose(float(jax.jit(term.energy)(uj, data)), B(C, cm, V), rtol=1e-8)
    g = np.asarray(jax.jit(jax.grad(term.energy))(uj, data)).reshape(-1, 2)
    g_ref = B.gradient(C, cm, V).reshape(-1, 2)
    np.testing.assert_allclose(g[nodes], g_ref[: len(nodes)], rtol=1e-8,
                               atol=1e-8 * np.abs(g_ref).max())
    K = _dense(mesh, np.asarray(jax.jit(term.element_hessians)(uj, data)))
    dofs = np.stack([2 * nodes, 2 * nodes + 1], 1).reshape(-1)
    H_ref = B.hessian(C, cm, V).toarray()[: 2 * len(nodes), : 2 * len(nodes)]
    np.testing.assert_allclose(K[np.ix_(dofs, dofs)], H_ref, rtol=1e-8,
                               atol=1e-8 * np.abs(H_ref).max())


@pytest.mark.parametrize("seed", range(3))
def test_friction_potential_matches_ipctk(seed, monkeypatch):
    """Lagged friction (normal forces, closest points and tangents frozen at ``u_ref``) against
    ipctk's FrictionPotential with displacements as velocities (dt = 1), on the convergent
    normal collisions as above: value and gradient."""
    monkeypatch.setattr(obstacles, "facing", lambda e, normal: jnp.ones((), e.dtype))
    mesh, term, c, u_lag, nodes, V_lag, V_rest, E = _block_against_polygon(seed)
    kappa, dhat, mu = 2.5, term.dhat, 0.5
    rng = np.random.default_rng(10 + seed)
    du = rng.normal(0.0, 2 * term.eps_v, mesh.n_dofs)  # both sides of eps_v
    cm = ipctk.CollisionMesh(V_rest, E)
    C = ipctk.NormalCollisions()
    C.use_area_weighting = True
    C.collision_set_type = ipctk.NormalCollisions.CollisionSetType.IMPROVED_MAX_APPROX
    C.build(cm, V_lag, dhat)
    TC = ipctk.TangentialCollisions()
    TC.build(cm, V_lag, C, ipctk.BarrierPotential(dhat, kappa), mu)
    F = ipctk.FrictionPotential(term.eps_v)
    U = np.concatenate([du.reshape(-1, 2)[nodes], np.zeros((len(V_lag) - len(nodes), 2))])
    c = dict(c, u_ref=jnp.asarray(u_lag))
    lam, beta, tang = jax.jit(term.lagged_friction)(jnp.asarray(u_lag), c)
    c = dict(c, lam=lam, beta=beta, tangent=tang)
    u = jnp.asarray(u_lag + du)

    def friction(uu):
        return term.energy(uu, {"contact": c}) - term.energy(
            uu, {"contact": dict(c, lam=jnp.zeros_like(lam))})

    assert len(TC) >= 3 and float(jnp.max(lam)) > 0
    np.testing.assert_allclose(float(jax.jit(friction)(u)), F(TC, cm, U), rtol=1e-8)
    g = np.asarray(jax.jit(jax.grad(friction))(u)).reshape(-1, 2)[nodes]
    g_ref = F.gradient(TC, cm, U).reshape(-1, 2)[: len(nodes)]
    np.testing.assert_allclose(g, g_ref, rtol=1e-7, atol=1e-8 * np.abs(g_ref).max())
    # The mollifier itself: f0 is C1 at eps and f0(0) = eps / 3.
    eps = 0.3
    y = jnp.array([0.0, 0.1, eps - 1e-9, eps + 1e-9, 1.0])
    np.testing.assert_allclose(friction_f0(y, eps), [eps / 3, -1e-3 / 0.27 + 0.01 / 0.3 + 0.1,
                                                     eps, eps, 1.0], rtol=1e-7)


def test_ccd_never_later_than_impact():
    """The contact term's step filter on random linear trajectories of a one-element body
    towards a polygon: never past ipctk's time of impact, and at least half of it for these
    mostly head-on approaches."""
    mesh = StructuredMesh(1, 1, 1.0, 1.0)
    poly = np.array([[-0.5, 1.6], [1.5, 1.4], [0.6, 2.5]])
    term = ContactTerm.create(mesh, ContactModel((Polygon(poly),), dhat_rel=0.01, capacity=4),
                              Material(thickness=1.0))
    surf = staircase_surface(mesh, jnp.ones(mesh.shape), 4)
    c = {"element": surf.element, "local": surf.local, "length": surf.length, "mask": surf.mask}
    E = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 4]])
    rng = np.random.default_rng(0)
    step = jax.jit(lambda uu, dd: term.max_step(uu, dd, {"contact": c}))
    hits = 0
    for _ in range(40):
        u0 = rng.normal(0.0, 0.05, 8)
        du = np.tile([rng.normal(0.0, 0.3), rng.uniform(0.5, 2.0)], 4) + rng.normal(0, 0.1, 8)
        V0 = np.concatenate([mesh.coords + u0.reshape(4, 2), poly])
        V1 = np.concatenate([mesh.coords + (u0 + du).reshape(4, 2), poly])
        cm = ipctk.CollisionMesh(np.concatenate([mesh.coords, poly]), E)
        toi = ipctk.compute_collision_free_stepsize(cm, V0, V1)
        alpha = float(step(jnp.asarray(u0), jnp.asarray(du)))
        assert alpha <= toi + 1e-9, (alpha, toi)
        if toi < 1.0:
            hits += 1
            assert alpha >= 0.5 * toi, (alpha, toi)
    assert hits >= 10
