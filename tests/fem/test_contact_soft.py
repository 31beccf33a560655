"""A deformable object on its own mesh: two-body Hertz, a 50 % squeeze, the coupled solve."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.contact import ContactModel, Wall
from fem_jax.contact.layer import ContactLayer
from fem_jax.contact.soft import SoftContactTerm, SoftDisc
from fem_jax.coupled import coupled_solve
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonStatus
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet

BODY = Material(E=1.5, nu=0.45, thickness=1.0)
SOFT = Material(E=0.5, nu=0.45, thickness=1.0)
FAR_WALL = Wall((0.0, 1.0), -100.0)


_SIMULATORS: dict = {}  # one compiled simulator per scene: parametrised cases share it


def _squeeze(h, m, R, delta, n, mu=0.0, gap_rel=0.05, tr=None, **model):
    """A block (8 x 3 mm, elements h) lowered by ``delta`` onto a soft half-disc below it in
    ``n`` steps (or moved along the pad translations ``tr [n_steps, 1, 2]``)."""
    mesh = StructuredMesh(int(round(8.0 / h)), int(round(3.0 / h)), 8.0, 3.0, -4.0, 0.0)
    if tr is None:
        tr = np.zeros((n, 1, 2))
        tr[:, 0, 1] = -np.linspace(0.0, delta, n + 1)[1:]
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("top")], tr)
    key = (h, m, R, mu, gap_rel, tuple(sorted(model.items())))
    if key not in _SIMULATORS:
        disc = SoftDisc((0.0, -R - gap_rel * h), R, SOFT, n_radial=m, mu=mu)
        scene = Scene(mesh, dirichlet, pad, 1, BODY,
                      contact=ContactModel((FAR_WALL,), soft=disc, **model))
        sim = make_simulator(scene)
        _SIMULATORS[key] = sim, jax.jit(sim)
    sim, run = _SIMULATORS[key]
    hist = run(jnp.ones(mesh.shape), jnp.asarray(path))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(hist))
    return mesh, sim, hist


def test_two_body_hertz_width_converges():
    """A soft half-disc (E/3) pressed by an elastic block: contact half-width against Hertz
    for two elastic cylinders-on-plane, ``1/E* = (1 - nu^2) (1/E1 + 1/E2)`` (measured -16.5 %,
    -5.7 %, -0.2 % at block elements 0.5, 0.25, 0.125 mm); the object carries what the pad
    pushes."""
    e_star = 1.0 / ((1 - 0.45 ** 2) * (1 / BODY.E + 1 / SOFT.E))
    errs = []
    for h, m in ((0.5, 16), (0.25, 32)):
        _, _, hist = _squeeze(h, m, 10.0, 0.25, 4)
        assert int(hist.status) == NewtonStatus.CONVERGED
        c = hist.contact
        assert np.all(np.asarray(c.min_distance) > 0)
        p = -float(hist.reactions[-1, 0, 1])
        np.testing.assert_allclose(float(c.force_normal[-1, 1]), -p, rtol=1e-6)
        a_hertz = np.sqrt(4.0 * p * 10.0 / (np.pi * e_star))
        errs.append(float(c.length[-1]) / 2.0 / a_hertz - 1.0)
    assert abs(errs[1]) < 0.1 and abs(errs[1]) < 0.6 * abs(errs[0]), errs


@pytest.mark.parametrize("lift", [0.5, 1.0])
def test_frictional_soft_contact_that_separates_converges(lift):
    """A block pressed 0.4 mm into a frictional soft disc, then lifted by ``lift`` while
    sliding 0.5 mm: the pairs that separate keep their lagged friction for that step, so their
    Hessians must stay in the solve (without them this step ran out of its Newton budget);
    after the lift nothing touches and no force remains."""
    tr = np.zeros((4, 1, 2))
    tr[:3, 0, 1] = -np.array([0.2, 0.3, 0.4])
    tr[3, 0] = (0.5, lift - 0.4)  # ends lift - 0.4 mm above the start: separated
    _, _, hist = _squeeze(0.5, 8, 5.0, 0.0, 4, mu=0.5, tr=tr)
    assert int(hist.status) == NewtonStatus.CONVERGED
    assert -float(hist.reactions[2, 0, 1]) > 0.05
    c = hist.contact
    assert np.all(np.asarray(c.min_distance) > 0)
    assert float(c.min_distance[-1]) > 0.1
    np.testing.assert_allclose(np.asarray(hist.reactions[-1]), 0.0, atol=1e-6)


def test_soft_disc_squeezed_to_half_its_radius_and_coupled_solve_is_exact():
    """Hard case: a frictional soft disc (R = 5 mm) squeezed by 2.5 mm: every step converges,
    nothing interpenetrates, the object's strain energy grows. Then the PCG two-body solve on
    the final tangent against a dense direct solve: relative residual <= 1e-10."""
    mesh, sim, hist = _squeeze(0.5, 10, 5.0, 2.5, 8, mu=0.5)
    assert int(hist.status) == NewtonStatus.CONVERGED
    c = hist.contact
    assert np.all(np.asarray(c.min_distance) > 0)
    assert np.all(np.diff(np.asarray(c.object_energy)) > 0)
    assert -float(hist.reactions[-1, 0, 1]) > 1.0
    # The tangent at the end of the squeeze (contact active over ~4 mm).
    layer = sim.contact
    u = jnp.concatenate([hist.u, c.object_u])

    @jax.jit
    def tangent(u, kappa):
        data, _, _, _ = layer.init_data(jnp.ones(mesh.shape), jnp.zeros_like(u), u.dtype)
        data = layer.lagged(u, dict(data, densities=jnp.ones(mesh.shape),
                                    contact=dict(data["contact"], kappa=kappa, u_ref=u)))
        return sim.potential.element_hessians(u, data)

    hess = tangent(u, c.kappa[-1])
    system = layer.system
    n = system.n_dofs
    K = np.zeros((n, n))
    ed = np.asarray(system.element_dofs)
    el = np.asarray(hess.elements + hess.contact)
    for e in range(ed.shape[0]):
        K[np.ix_(ed[e], ed[e])] += el[e]
    pd, pm = np.asarray(hess.pair_dofs), np.asarray(hess.pairs)
    for p in range(pd.shape[0]):
        K[np.ix_(pd[p], pd[p])] += pm[p]
    assert np.abs(pm).max() > 0  # the bodies are coupled
    pad_dofs = np.isin(np.arange(mesh.n_dofs), StructuredMesh.dofs(mesh.edge_nodes("top")))
    fixed = np.concatenate([pad_dofs, layer.object_fixed()])
    rng = np.random.default_rng(0)
    rhs = np.where(fixed, 0.0, rng.normal(size=n))
    x, status = jax.jit(lambda: coupled_solve(system, hess, jnp.asarray(fixed), jnp.asarray(rhs),
                                              jnp.zeros(n)))()
    assert int(status) == 0
    free = ~fixed
    x_ref = np.zeros(n)
    x_ref[free] = np.linalg.solve(K[np.ix_(free, free)], rhs[free])
    res = np.linalg.norm(K[np.ix_(free, free)] @ np.asarray(x)[free] - rhs[free])
    assert res <= 1e-10 * np.linalg.norm(rhs[free])
    np.testing.assert_allclose(np.asarray(x), x_ref, rtol=1e-7, atol=1e-9 * np.abs(x_ref).max())


@pytest.mark.parametrize("gap_rel, ok", [(-0.5, False), (0.0, False), (0.05, True)])
def test_soft_object_start_check(gap_rel, ok):
    """A soft disc overlapping or touching the body at rest is refused, with its distance;
    one 0.05 h away is not."""
    mesh = StructuredMesh(8, 3, 8.0, 3.0, -4.0, 0.0)
    disc = SoftDisc((0.0, -5.0 - gap_rel * 1.0), 5.0, SOFT, n_radial=8)
    layer = ContactLayer.create(mesh, ContactModel((FAR_WALL,), soft=disc), BODY)
    u0 = jnp.zeros(mesh.n_dofs + disc.mesh.n_dofs)
    _, _, start_ok, start = jax.jit(layer.init_data, static_argnums=2)(
        jnp.ones(mesh.shape), u0, jnp.float64)
    assert bool(start_ok) == ok
    if ok:
        np.testing.assert_allclose(float(start[3]), gap_rel, atol=1e-9)
    else:
        assert float(start[3]) <= 0
    assert int(start[1]) == -1  # the soft object, not a rigid pair, is the closest


def test_soft_pair_hessians_when_the_last_chunk_overlaps(monkeypatch):
    """As many pair slots as active pairs and chunks of one slot fewer: the second chunk would
    run past the slots, so it starts one slot earlier and computes that slot again. The
    assembled coupling blocks (exact and projected) are those of one chunk of every slot."""
    def assembled(layer, u, data):
        hess = jax.jit(layer.soft.element_hessians)(u, data)
        edofs = np.asarray(layer.system.element_dofs)
        n = layer.mesh.n_dofs + layer.soft.obj.mesh.n_dofs
        return _assembled(hess, edofs, n), _assembled(hess, edofs, n, exact=False)

    args = dict(press=0.03, slide=0.05, noise=(0.002, 0.002), ref=0.5)
    layer, u, data = _block_over_disc(1, **args)
    n_active = int(layer.soft._pairs(u, data)[3])
    assert n_active >= 3
    layer, u, data = _block_over_disc(1, **args, pair_capacity=n_active)
    term = layer.soft
    assert int(term._pairs(u, data)[3]) == n_active == term.pair_capacity
    monkeypatch.setattr(SoftContactTerm, "_few_slots", property(lambda self: n_active))
    one_chunk = assembled(layer, u, data)
    monkeypatch.setattr(SoftContactTerm, "_few_slots", property(lambda self: n_active - 1))
    two_chunks = assembled(layer, u, data)
    scale = np.abs(one_chunk[0]).max()
    assert scale > 0
    for a, b in zip(two_chunks, one_chunk, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale)


def test_pair_capacity_overflow_is_a_status():
    """More active body-object pairs than ``pair_capacity``: the step is CAPACITY_EXCEEDED
    (with the overflow counted), not a silent slow or failed solve."""
    _, _, hist = _squeeze(0.5, 8, 5.0, 0.3, 2, pair_capacity=2)
    assert int(hist.status) == NewtonStatus.CAPACITY_EXCEEDED
    k = int(hist.failed_step)
    assert int(hist.contact.pair_overflow[k]) > 0


def _block_over_disc(seed, press, slide, noise, ref, **model):
    """A 16 x 6 block over a frictional soft disc (gap 0.025 mm, dhat 0.05 mm), lowered by
    ``press`` and slid by ``slide`` (mm) with random jitter ``noise = (body, disc)`` (mm),
    friction lagged at 0.9 u and the reference state ``ref * u``: ``(layer, u, data)``;
    ``model``: more :class:`ContactModel` options."""
    mesh = StructuredMesh(16, 6, 8.0, 3.0, -4.0, 0.0)
    disc = SoftDisc((0.0, -5.025), 5.0, SOFT, n_radial=8, mu=0.5)
    layer = ContactLayer.create(mesh, ContactModel((FAR_WALL,), soft=disc, **model), BODY)
    n1, n2 = mesh.n_dofs, disc.mesh.n_dofs
    rng = np.random.default_rng(seed)
    u = np.zeros(n1 + n2)
    u[0:n1:2] = slide
    u[1:n1:2] = -press + rng.normal(0.0, noise[0], n1 // 2)
    u[n1:] = rng.normal(0.0, noise[1], n2)
    u = jnp.asarray(u)
    data = layer.init_data(jnp.ones(mesh.shape), jnp.zeros(n1 + n2), jnp.float64)[0]
    data["contact"]["kappa"] = jnp.asarray(300.0)
    data = layer.lagged(0.9 * u, data)
    data["contact"]["u_ref"] = ref * u
    return layer, u, data


def test_compacted_pairs_give_the_energy_of_all_pairs():
    """A block pressed to within dhat of the soft disc, with a lagged friction state: the
    energy and gradient over the compacted pairs equal the sum over all 16 x 32 segment pairs
    (the pair arithmetic broadcast over ``[S1, S2]``), and the step filter's candidates miss
    no pair a random step brings into contact (the step is safe)."""
    layer, u, data = _block_over_disc(0, press=0.03, slide=0.0, noise=(0.005, 0.003), ref=0.8)
    term = layer.soft
    n1, n2 = layer.mesh.n_dofs, term.obj.mesh.n_dofs

    def dense(x):
        c, s = data["contact"], data["soft"]
        len_g, len_o, mask = term._lengths_mask(c)
        return jnp.sum(term._core(term._points(x, c), term._points(c["u_ref"], c), len_g, len_o,
                                  mask, c["kappa"], s["lam"], s["beta"], s["tangent"]))

    n_pairs = int(term._pairs(u, data)[3])
    assert 4 <= n_pairs <= term.pair_capacity
    np.testing.assert_allclose(float(jax.jit(term.energy)(u, data)), float(jax.jit(dense)(u)),
                               rtol=1e-12)
    g, g_ref = (np.asarray(jax.jit(jax.grad(f))(u)) for f in
                (lambda x: term.energy(x, data), dense))
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=1e-12 * np.abs(g_ref).max())
    max_step, distances = jax.jit(term.max_step), jax.jit(term._distances)
    for seed in range(5):
        du = jnp.asarray(np.random.default_rng(seed).normal(0.0, 0.05, n1 + n2))
        alpha = float(max_step(u, du, data))
        assert 0 < alpha <= 1
        assert float(jnp.min(distances(u + alpha * du, data["contact"]))) > 0


def _assembled(hess, edofs, n, exact=True):
    """Dense matrix of a term's :class:`CoupledHessian` (its exact or its projected blocks)."""
    contact, pairs = ((hess.contact, hess.pairs) if exact
                      else (hess.contact_psd, hess.pairs_psd))
    k = np.zeros((n, n))
    el = np.asarray(hess.elements + contact)
    for e in range(edofs.shape[0]):
        k[np.ix_(edofs[e], edofs[e])] += el[e]
    for p, dofs in zip(np.asarray(pairs), np.asarray(hess.pair_dofs), strict=True):
        np.add.at(k, (dofs[:, None], dofs[None, :]), p)
    return k


@pytest.mark.parametrize("press, slots", [(0.005, None), (0.02, None), (0.03, None),
                                          (0.045, None), (0.03, 3)])
def test_soft_pair_hessians_are_exact_with_a_projected_fallback(press, slots, monkeypatch):
    """A block lowered by ``press`` (its gap 0.025 mm, dhat 0.05 mm: pairs from just inside
    dhat to close contact) onto a frictional soft disc and slid along it, lagged friction from
    a state before: the assembled coupling blocks equal the autodiff Hessian of the contact
    energy (Newton's first tangent; the projected ones alone converge linearly where a pair
    has negative curvature), and the projected blocks, Newton's fallback, are positive
    semi-definite and differ from them. The pair Hessians are computed a few slots at a time:
    all active pairs in one chunk by default, in several with ``slots=3``."""
    if slots is not None:
        monkeypatch.setattr(SoftContactTerm, "_few_slots", property(lambda self: slots))
    layer, u, data = _block_over_disc(1, press=press, slide=0.05, noise=(0.002, 0.002), ref=0.5)
    term = layer.soft
    n1, n2 = layer.mesh.n_dofs, term.obj.mesh.n_dofs
    n_active = int(term._pairs(u, data)[3])
    assert n_active >= 2
    assert (slots is None) == (n_active <= term._few_slots)
    if slots is not None:
        assert term.pair_capacity % slots != 0
    hess = jax.jit(term.element_hessians)(u, data)
    edofs = np.asarray(layer.system.element_dofs)
    k_exact = _assembled(hess, edofs, n1 + n2)
    k_ref = np.asarray(jax.jit(jax.hessian(term.energy))(u, data))
    scale = np.abs(k_ref).max()
    assert scale > 0
    np.testing.assert_allclose(k_exact, k_ref, rtol=0, atol=1e-10 * scale)
    k_psd = _assembled(hess, edofs, n1 + n2, exact=False)
    assert np.linalg.eigvalsh(k_psd).min() >= -1e-10 * scale
    assert np.abs(k_psd - k_exact).max() > 1e-6 * scale
