"""Contact in the simulator: effects, statuses, friction law, Hertz, intersection-free steps."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.contact import ContactModel, ContactTerm, Disc, Polygon, Wall, staircase_surface
from fem_jax.contact.layer import ContactLayer
from fem_jax.contact.soft import SoftDisc
from fem_jax.hertz import half_width, press_scene
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonConfig, NewtonStatus
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet

MAT = Material(E=1.5, nu=0.45, thickness=1.0)


def _press(mesh, n_steps, dy, dx=0.0, n_press=None):
    """Top pad pressed down by ``dy`` over ``n_press`` steps, then moved by ``dx`` along x."""
    n_press = n_steps if n_press is None else n_press
    tr = np.zeros((n_steps, 1, 2))
    tr[:, 0, 1] = -dy * np.minimum(np.arange(1, n_steps + 1) / n_press, 1.0)
    if n_steps > n_press:
        tr[n_press:, 0, 0] = dx * np.arange(1, n_steps - n_press + 1) / (n_steps - n_press)
    return pad_dirichlet(mesh, [mesh.edge_nodes("top")], tr)


def test_scene_without_contact_builds_no_contact_term():
    """No contact declared: no contact term at all. Contact declared with an obstacle out of
    reach: the same displacements and Newton iterations as without it."""
    mesh = StructuredMesh(8, 3, 8.0, 3.0)
    dirichlet, pad, path = _press(mesh, 3, 0.3)
    plain = make_simulator(Scene(mesh, dirichlet, pad, 1, MAT))
    assert plain.contact is None
    assert [type(t).__name__ for t in plain.potential.terms] == ["ElasticTerm"]
    far = make_simulator(Scene(mesh, dirichlet, pad, 1, MAT,
                               contact=ContactModel((Wall((0.0, 1.0), -5.0, is_object=True),))))
    h0 = jax.jit(plain)(jnp.ones(mesh.shape), jnp.asarray(path))
    h1 = jax.jit(far)(jnp.ones(mesh.shape), jnp.asarray(path))
    assert h0.contact is None and int(h0.status) == int(h1.status) == NewtonStatus.CONVERGED
    np.testing.assert_array_equal(h0.iterations, h1.iterations)
    np.testing.assert_allclose(h0.u, h1.u, rtol=0, atol=1e-12)
    assert np.all(np.asarray(h1.contact.force_normal) == 0)


def test_start_statuses_and_near_contact_start():
    """A disc overlapping the body is refused with its pair and distance (touching and the
    other intersections: ``test_start_check_catches_every_intersection``); a contact
    boundary over capacity is refused; a disc closer than dhat at rest is simulated (no NaN,
    the gap stays positive)."""
    mesh = StructuredMesh(8, 3, 8.0, 3.0)
    dirichlet, pad, path = _press(mesh, 2, 0.0)
    path = -path  # the pad lifts the body towards the disc above it
    dhat = 0.1 * 1.0
    for gap, expect in ((-0.2, NewtonStatus.START_INTERSECTING),
                        (0.5 * dhat, NewtonStatus.CONVERGED)):
        disc = Disc((4.0, 3.0 + 2.0 + gap), 2.0)
        tr = np.zeros((2, 1, 2))
        tr[:, 0, 1] = [0.02, 0.04]
        lift, lift_pad, up = pad_dirichlet(mesh, [mesh.edge_nodes("bottom")], tr)
        scene = Scene(mesh, lift, lift_pad, 1, MAT, contact=ContactModel((disc,)))
        sim = jax.jit(make_simulator(scene))
        h = sim(jnp.ones(mesh.shape), jnp.asarray(up))
        assert int(h.status) == expect, gap
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(h))
        np.testing.assert_allclose(float(h.contact.start_distance), gap, atol=1e-12)
        if expect == NewtonStatus.CONVERGED:
            assert np.all(np.asarray(h.contact.min_distance) > 0)
            assert float(h.contact.force_normal[-1, 1]) > 0  # the body pushes the disc up
        else:
            assert int(h.failed_step) == 0
    small = Scene(mesh, dirichlet, pad, 1, MAT,
                  contact=ContactModel((Wall((0.0, 1.0), -1.0),), capacity=10))
    h = jax.jit(make_simulator(small))(jnp.ones(mesh.shape), jnp.asarray(path))
    assert int(h.status) == NewtonStatus.CAPACITY_EXCEEDED and int(h.contact.segments) == 22


@pytest.mark.parametrize("case", ["disc touching", "disc embedded", "triangle embedded",
                                  "sliver through", "displaced into slab", "edge on the boundary",
                                  "clear", "clear, edges in line with the boundary"])
def test_start_check_catches_every_intersection(case):
    """Intersections without a boundary node inside the obstacle: an obstacle embedded in
    solid material, a sliver crossing the body between its nodes, a start displacement ``u0``
    that puts the body into a slab, a polygon edge lying on the body's boundary. Clear starts
    pass, also a polygon whose edges lie on the lines of the body's boundary segments but away
    from them (collinear is not crossing). Each overlap names a pair of the overlapping
    obstacle."""
    mesh = StructuredMesh(8, 3, 8.0, 3.0)
    u0 = np.zeros(mesh.n_dofs)
    obstacle = {
        "disc touching": Disc((4.0, 5.0), 2.0),
        "disc embedded": Disc((4.0, 1.5), 0.5),
        "triangle embedded": Polygon(np.array([[3.5, 1.2], [4.5, 1.2], [4.0, 1.8]])),
        "sliver through": Polygon(np.array([[-1.0, 0.4], [9.0, 0.4], [9.0, 0.45],
                                            [-1.0, 0.45]])),
        "displaced into slab": Polygon(np.array([[-1.0, -2.0], [9.0, -2.0], [9.0, -0.5],
                                                 [-1.0, -0.5]])),
        "edge on the boundary": Polygon(np.array([[2.0, 3.0], [5.0, 3.0], [5.0, 5.0],
                                                  [2.0, 5.0]])),
        "clear": Polygon(np.array([[-1.0, -2.0], [9.0, -2.0], [9.0, -0.5], [-1.0, -0.5]])),
        "clear, edges in line with the boundary": Polygon(np.array([[10.0, 0.0], [12.0, 0.0],
                                                                    [12.0, 3.0], [10.0, 3.0]])),
    }[case]
    if case == "displaced into slab":
        u0[1::2] = -1.0
    clear = case.startswith("clear")
    # Alone, and behind a wall that touches nothing (pair 0, as in the grasp scenes): an
    # overlap names the obstacle's pair, never the wall's.
    wall = Wall((0.0, 1.0), -3.0)
    for obstacles in ((obstacle,), (wall, obstacle)):
        layer = ContactLayer.create(mesh, ContactModel(obstacles), MAT)
        _, _, ok, start = jax.jit(layer.init_data, static_argnums=2)(
            jnp.ones(mesh.shape), jnp.asarray(u0), jnp.float64)
        assert bool(ok) == clear, case
        assert (float(start[3]) > 0) == clear
        if not clear:
            first = obstacles[0].n_pairs if len(obstacles) == 2 else 0
            assert first <= int(start[2]) < first + obstacle.n_pairs, (case, int(start[2]))


def test_pin_centred_on_an_unused_slot_stays_finite():
    """Empty surface slots point at element 0's bottom edge: a pin centred on that edge (a
    quarter model of a pin in a hole) must not put a NaN in the gradient."""
    mesh = StructuredMesh(8, 8, 4.0, 4.0)
    xc = mesh.centroids.reshape(-1, 2)
    rho = np.ones(mesh.n_elements)
    rho[np.hypot(xc[:, 0], xc[:, 1]) < 2.0] = 0.0
    tr = np.zeros((2, 1, 2))
    tr[:, 0, 0] = [-0.05, -0.1]
    d, p, path = pad_dirichlet(mesh, [mesh.edge_nodes("right")], tr)
    d[mesh.dofs(mesh.edge_nodes("bottom"), "y")] = True
    d[mesh.dofs(mesh.edge_nodes("left"), "x")] = True
    sim = make_simulator(Scene(mesh, d, p, 1, MAT, contact=ContactModel((Disc((0.0, 0.0), 1.5),))))
    h = jax.jit(sim)(jnp.asarray(rho.reshape(mesh.shape)), jnp.asarray(path))
    assert int(h.status) == NewtonStatus.CONVERGED
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(h))


def test_scene_rejects_inconsistent_contact_options():
    mesh = StructuredMesh(4, 2, 4.0, 2.0)
    dirichlet, pad, _ = pad_dirichlet(mesh, [mesh.edge_nodes("left")], np.zeros((1, 1, 2)))
    model = ContactModel((Wall(),))
    with pytest.raises(ValueError, match="mapped"):
        Scene(mesh, dirichlet, pad, 1, MAT, coords=mesh.coords * 1.1, contact=model)
    with pytest.raises(ValueError, match="node_threshold"):
        Scene(mesh, dirichlet, pad, 1, MAT, contact=ContactModel((Wall(),), solid_threshold=0.01))
    with pytest.raises(ValueError, match="thickness"):
        Scene(mesh, dirichlet, pad, 1, MAT, contact=ContactModel(
            (Wall(),), soft=SoftDisc((2.0, -5.0), 3.0, Material(E=0.5, thickness=20.0))))


def test_friction_block_sticks_then_slides_at_mu_n():
    """A block pressed on a rough wall (mu = 0.5) by its top pad, then dragged along it: the
    friction force stays below mu N while the contact sticks and reaches mu N (within 2%) once
    it slides; the pad reaction agrees with the contact force; nothing interpenetrates."""
    mu = 0.5
    mesh = StructuredMesh(10, 3, 10.0, 3.0, y0=0.05)
    wall = Wall((0.0, 1.0), 0.0, mu=mu, is_object=True)
    dirichlet, pad, path = _press(mesh, 12, 0.15, dx=1.0, n_press=4)
    sim = jax.jit(make_simulator(Scene(mesh, dirichlet, pad, 1, MAT,
                                       contact=ContactModel((wall,)))))
    h = sim(jnp.ones(mesh.shape), jnp.asarray(path))
    assert int(h.status) == NewtonStatus.CONVERGED
    c = h.contact
    assert np.all(np.asarray(c.min_distance) > 0)
    fn, ft = -np.asarray(c.force_normal[:, 1]), np.asarray(c.force_tangential[:, 0])
    assert np.all(fn[3:] > 0.05)
    ratio = np.abs(ft) / fn
    # Pressing only: no tangential load; first drag step sticks; then full sliding.
    assert np.all(ratio[:4] < 0.05 * mu)
    assert 0.05 * mu < ratio[4] < 0.9 * mu
    np.testing.assert_allclose(ratio[-4:], mu, rtol=2e-2)
    # Equilibrium: the pad's force on the block is the block's force on the wall.
    force = np.asarray(c.force_normal + c.force_tangential)
    np.testing.assert_allclose(np.asarray(h.reactions[:, 0]), force, rtol=1e-6,
                               atol=1e-6 * fn.max())


def test_extrapolated_start_gives_the_predictor_states_in_fewer_iterations():
    """The friction block pressed (4 steps), then dragged (8 steps), and a disc pressed into a
    block: each step started from the last step's increment reaches the states of the tangent
    predictor to Newton's tolerance, in fewer iterations; at the turn from pressing to
    dragging (a new direction) it falls back to the predictor; nothing interpenetrates."""
    mesh = StructuredMesh(10, 3, 10.0, 3.0, y0=0.05)
    wall = Wall((0.0, 1.0), 0.0, mu=0.5, is_object=True)
    drag = (mesh, ContactModel((wall,)), *_press(mesh, 12, 0.15, dx=1.0, n_press=4))
    block = StructuredMesh(16, 10, 8.0, 5.0)  # the Hertz half block, lifted into a rough disc
    bottom, left = block.edge_nodes("bottom"), block.edge_nodes("left")
    held = np.zeros(block.n_dofs, bool)
    held[2 * bottom] = held[2 * bottom + 1] = held[2 * left] = True
    lift_pad = np.full(block.n_dofs, -1, np.int32)
    lift_pad[2 * bottom] = lift_pad[2 * bottom + 1] = 0
    lift = np.zeros((6, block.n_dofs))
    lift[:, 2 * bottom + 1] = np.linspace(0, 0.06, 7)[1:, None]
    disc = Disc((0.0, 5.0 + 20.0 + 0.025), 20.0, mu=0.3)
    press = (block, ContactModel((disc,)), held, lift_pad, lift)
    for mesh, model, dirichlet, pad, path in (drag, press):
        runs = []
        for extrapolate in (False, True):
            scene = Scene(mesh, dirichlet, pad, 1, MAT, contact=model,
                          newton=NewtonConfig(rtol=1e-9), extrapolate=extrapolate)
            h = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape), jnp.asarray(path))
            assert int(h.status) == NewtonStatus.CONVERGED
            assert np.all(np.asarray(h.contact.min_distance) > 0)
            runs.append(h)
        plain, fast = runs
        scale = np.abs(np.asarray(plain.reactions)).max()
        np.testing.assert_allclose(fast.reactions, plain.reactions, atol=1e-6 * scale)
        np.testing.assert_allclose(fast.u, plain.u, atol=1e-6 * np.abs(plain.u).max())
        its_plain, its_fast = np.asarray(plain.iterations), np.asarray(fast.iterations)
        assert its_fast.sum() < its_plain.sum()
    # the drag's first step changes direction: no increment to extrapolate along
    assert its_fast[0] == its_plain[0]


@functools.cache
def _hertz(h, full=False, dhat_rel=0.1, R=20.0, W=8.0, H=5.0, delta=0.06, n=4):
    """A block lifted by ``delta`` into a rigid disc of radius ``R`` (plane strain, rigid
    indenter): the half model (symmetry edge at x = 0, a mesh edge whose top corner node is
    under the disc's centre) or the full block (``2 W`` wide, centre over its middle node).
    Returns the force per unit length ``P`` (both halves), the measured and Hertz contact
    half-widths ``a, a_hertz``, Hertz's peak ``p0``, and the pairs that carry load (pressed,
    weight at least 1 % of an element's length): ``x`` (mm from the centre), ``pressure``
    (MPa), ``weight`` (mm^2) and whether their segment counts as in contact."""
    scene, path = press_scene(h, MAT, dhat_rel=dhat_rel, full=full, R=R, W=W, H=H,
                              delta=delta, n=n)
    mesh = scene.mesh
    rho = jnp.ones(mesh.shape)
    hist = jax.jit(make_simulator(scene))(rho, jnp.asarray(path))
    assert int(hist.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(hist.contact.min_distance) > 0)
    halves = 1.0 if full else 2.0
    p = halves * float(hist.contact.force_normal[-1, 1])  # N per mm, both halves
    np.testing.assert_allclose(p, halves * float(hist.reactions[-1, 0, 1]), rtol=1e-6)
    a_hertz = half_width(p, R, MAT)
    term = ContactTerm.create(mesh, scene.contact, MAT)
    c = term.surface_data(staircase_surface(mesh, rho, term.capacity), hist.contact.kappa[-1],
                          jnp.zeros(mesh.n_dofs))
    point, pressure, weight = (np.asarray(v) for v in term.pair_pressures(hist.u, c))
    segment_on = np.asarray(pressure.max(axis=1) > term.contact_pressure)  # per segment
    on = (pressure > 0) & (weight > 0.01 * h * MAT.thickness)
    return {"P": p, "a": float(hist.contact.length[-1]) / (2.0 if full else 1.0),
            "a_hertz": a_hertz, "p0": 2.0 * p / (np.pi * a_hertz), "x": point[on][:, 0],
            "pressure": pressure[on], "weight_on": float(weight[segment_on].sum()),
            "length": float(hist.contact.length[-1])}


def test_hertz_contact_width_converges():
    """Contact half-width of a rigid cylinder on an elastic block against Hertz: the error
    falls under refinement (measured +29% at h = 0.4 mm, +19% at 0.2, +5% at 0.1: the
    barrier's reach dhat = 0.1 h smears the contact edge; the fine-mesh table is in
    docs/contact.md)."""
    errs = [r["a"] / r["a_hertz"] - 1.0 for r in (_hertz(0.4), _hertz(0.2))]
    assert 0 < errs[1] < 0.25 and errs[1] < 0.8 * errs[0], errs


@pytest.mark.parametrize("gap", [1.0, 1.0 - 1e-9, 0.999, 0.5])
def test_initial_kappa_ignores_a_barrier_gradient_of_rounding_size(gap):
    """IPC's start stiffness ``argmin |g_E + kappa g_B|``: a pair at dhat up to rounding (the
    Hertz half block's corner node at rest) has a barrier gradient near 1e-32, and the ratio
    with ``g_E``'s rounding noise would be any kappa up to 100 kappa_min; it is kappa_min.
    Where the barrier is really engaged the rule balances the forces."""
    mesh = StructuredMesh(20, 10, 2.0, 1.0)
    h = mesh.hx
    model = ContactModel((Disc((0.0, 1.0 + 20.0 + gap * 0.05 * h), 20.0),), dhat_rel=0.05)
    term = ContactTerm.create(mesh, model, MAT)
    surf = staircase_surface(mesh, jnp.ones(mesh.shape), term.capacity)
    cap, k = term.capacity, term.n_pairs
    c = {"element": surf.element, "local": surf.local, "length": surf.length, "mask": surf.mask,
         "kappa": jnp.asarray(1.0), "lam": jnp.zeros((cap, k)), "beta": jnp.zeros((cap, k)),
         "tangent": jnp.zeros((cap, k, 2)), "u_ref": jnp.zeros(mesh.n_dofs)}
    g_b = term.barrier_gradient(jnp.zeros(mesh.n_dofs), {"contact": c})
    free = jnp.ones(mesh.n_dofs, bool)
    noise = 1e-16 * np.random.default_rng(0).normal(size=mesh.n_dofs)
    engaged = gap <= 0.999  # a pair 1e-3 dhat inside dhat already pushes
    kappa = float(term.initial_kappa(jnp.asarray(noise) - 30.0 * term.kappa_min * g_b, g_b, free))
    np.testing.assert_allclose(kappa, 30.0 * term.kappa_min if engaged else term.kappa_min,
                               rtol=1e-6)


@pytest.mark.parametrize("full", [False, True], ids=["half model", "full block"])
def test_hertz_pressure_profile(full):
    """Every pair that carries load at |x| <= 0.6 a, the corner node on the symmetry edge
    included, presses within 2 % of Hertz's profile ``p0 sqrt(1 - x^2 / a^2)`` (a, p0 from the
    measured force; measured 0.9 % at h = 0.2 mm, dhat = 0.05 h, where the old weighting read
    0.52-0.95 of p0 from the symmetry edge outwards), the largest within 2 % of p0, and the
    pairs' weights over the segments in contact add up to the contact length (to the
    segments' stretch)."""
    r = _hertz(0.2, full, dhat_rel=0.05)
    x, p = r["x"], r["pressure"]
    inner = np.abs(x) <= 0.6 * r["a_hertz"]
    assert np.sum(inner) >= (10 if full else 5)
    ref = r["p0"] * np.sqrt(1.0 - (x[inner] / r["a_hertz"]) ** 2)
    np.testing.assert_allclose(p[inner], ref, rtol=0.02)
    np.testing.assert_allclose(p.max(), r["p0"], rtol=0.02)
    np.testing.assert_allclose(r["weight_on"], r["length"], rtol=0.01)


def test_step_filter_prevents_tunnelling():
    """A body stepping clean through a thin sliver in one Newton step: the barrier alone would
    accept the far side (finite energy there), the step filter stops the step before the
    sliver."""
    mesh = StructuredMesh(2, 1, 2.0, 1.0)
    sliver = Polygon(np.array([[-1.0, 2.0], [3.0, 2.0], [3.0, 2.05], [-1.0, 2.05]]))
    term = ContactTerm.create(mesh, ContactModel((sliver,), capacity=8), MAT)
    surf = staircase_surface(mesh, jnp.ones(mesh.shape), 8)
    n_pairs = term.n_pairs
    c = {"element": surf.element, "local": surf.local, "length": surf.length, "mask": surf.mask,
         "kappa": jnp.asarray(term.kappa_min), "lam": jnp.zeros((8, n_pairs)),
         "beta": jnp.zeros((8, n_pairs)), "tangent": jnp.zeros((8, n_pairs, 2)),
         "u_ref": jnp.zeros(mesh.n_dofs)}
    du = jnp.tile(jnp.array([0.0, 3.0]), mesh.n_nodes)  # top at y = 4: past the sliver
    data = {"contact": c}
    assert np.isfinite(float(term.energy(du, data)))
    assert float(term.energy(du, data)) == 0.0
    alpha = float(term.max_step(jnp.zeros(mesh.n_dofs), du, data))
    assert 0 < alpha < 1.0 / 3.0  # the top (y = 1) meets the sliver (y = 2) at alpha = 1/3
    assert float(term.min_distance(alpha * du, c)) > 0


@pytest.mark.parametrize("bad", [{"dhat_rel": 0.0}, {"capacity": 0}, {"ccd_separation": 1.0},
                                 {"friction_iterations": 0}, {"obstacles": ()}])
def test_contact_model_rejects_bad_options(bad):
    kw = {"obstacles": (Wall(),)} | bad
    with pytest.raises(ValueError):
        ContactModel(**kw)


@pytest.mark.parametrize("mu, slides", [(0.5, False), (0.49, True)])
def test_frictional_slope_with_inertia(mu, slides):
    """A block on a rough plane inclined at tan(theta) = 0.5 under gravity (Newmark; the plane
    horizontal, gravity tilted). mu = 0.49: it slides with a = g cos(theta) (tan(theta) - mu)
    (within 10 %; measured -4.8 % at t = 0.2 s). mu = 0.5, the threshold itself: it holds, up to
    the smoothed law's creep at constant speed (measured 2.9 eps_v per step), against
    0.17 mm per step at the end of the slide."""
    mesh = StructuredMesh(8, 2, 8.0, 2.0, y0=0.1)  # resting just at dhat = 0.1 mm
    mat = Material(E=1.5, nu=0.45, thickness=1.0, density=1.1e-9)
    theta, g = np.arctan(0.5), 9810.0  # g in mm/s^2
    n_steps, dt = 20, 0.01
    model = ContactModel((Wall((0.0, 1.0), 0.0, mu=mu),), eps_v_rel=1e-3)
    scene = Scene(mesh, np.zeros(mesh.n_dofs, bool), np.full(mesh.n_dofs, -1, np.int32), 0, mat,
                  inertia=True, loads=True, dt=dt, contact=model,
                  record_dofs=2 * mesh.edge_nodes("bottom"))
    from fem_jax.hyperelastic import ElasticTerm

    mass = np.asarray(ElasticTerm.create(mesh, mat).lumped_mass(
        {"densities": jnp.ones(mesh.shape)}))
    f = np.zeros(mesh.n_dofs)
    f[0::2] = mass[0::2] * g * np.sin(theta)
    f[1::2] = -mass[1::2] * g * np.cos(theta)
    h = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape), jnp.zeros((n_steps, mesh.n_dofs)),
                                       jnp.asarray(np.repeat(f[None], n_steps, axis=0)))
    assert int(h.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(h.contact.min_distance) > 0)
    x = np.asarray(h.u_record).mean(axis=1)
    eps_v = 1e-3 * 1.0
    if slides:
        a = g * np.cos(theta) * (np.tan(theta) - mu)
        np.testing.assert_allclose(x[-1], 0.5 * a * (n_steps * dt) ** 2, rtol=0.1)
    else:
        step = np.diff(x)
        assert np.all(step[-5:] < 5 * eps_v)
        assert step[-1] < 1.1 * step[5]  # no acceleration


@pytest.mark.parametrize("slots", [None, 2])
def test_contact_hessians_of_active_segments_equal_the_full_hessian(slots, monkeypatch):
    """Only segments within dhat of an obstacle or holding lagged friction have Hessians; they
    are computed a few slots at a time (``slots=None``: the default, all active ones fit in
    one chunk; ``slots=2``: more are active than the slots hold, so several chunks). Either
    way the assembled tangent is autodiff's Hessian of the contact energy, friction
    included."""
    if slots is not None:
        monkeypatch.setattr(ContactTerm, "_active_slots", lambda self, n: slots)
    mesh = StructuredMesh(10, 3, 10.0, 3.0, y0=0.05)
    wall = Wall((0.0, 1.0), 0.0, mu=0.5, is_object=True)
    disc = Disc((5.0, 4.5), 1.2, mu=0.5)  # far from every segment
    layer = ContactLayer.create(mesh, ContactModel((wall, disc)), MAT)
    rigid = layer.rigid
    rng = np.random.default_rng(0)
    # The block lowered to 0.04 mm above the wall (dhat 0.1 mm), then moved a little: the
    # bottom row in the barrier's range with lagged friction from the lowered state.
    u_ref = jnp.tile(jnp.array([0.0, -0.01]), mesh.n_nodes)
    u = u_ref + jnp.asarray(0.002 * rng.standard_normal(mesh.n_dofs))
    data, _, ok, _ = layer.init_data(jnp.ones(mesh.shape), jnp.zeros_like(u), u.dtype)
    assert bool(ok)
    data = layer.lagged(u_ref, dict(data, densities=jnp.ones(mesh.shape), contact=dict(
        data["contact"], kappa=10.0 * rigid.kappa_min, u_ref=u_ref)))
    assert float(jnp.abs(data["contact"]["lam"]).max()) > 0
    active = int(jnp.sum(rigid._active(u, data["contact"])))
    assert active >= 8  # the bottom row
    assert (slots is None) == (active <= rigid._active_slots(rigid.capacity))
    ke = np.asarray(jax.jit(rigid.element_hessians)(u, data))
    K = np.zeros((mesh.n_dofs, mesh.n_dofs))
    for e, d in enumerate(mesh.element_dofs):
        K[np.ix_(d, d)] += ke[e]
    ref = np.asarray(jax.jit(jax.hessian(rigid.energy))(u, data))
    assert np.abs(ref).max() > 0
    np.testing.assert_allclose(K, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
