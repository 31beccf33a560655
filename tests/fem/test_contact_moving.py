"""Rigid obstacles that follow a prescribed rigid motion (``ContactModel.moving``): geometry in
the obstacle's frame, the body-pose Hessian, the step filter along a moving obstacle, and
simulations held against frame invariance, equilibrium, Coulomb's law and momentum."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.contact import ContactModel, ContactTerm, Disc, Polygon, Wall, staircase_surface
from fem_jax.hyperelastic import ElasticTerm
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonStatus
from fem_jax.potential import CoupledHessian
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet

MAT = Material(E=1.5, nu=0.45, thickness=1.0)
BODY = StructuredMesh(4, 2, 4.0, 2.0)  # h = 1 mm, dhat = 0.1 mm


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _rest_of(world, pose):
    """The rest obstacle that ``pose = (tx, ty, theta)`` carries onto ``world``."""
    t, r = np.asarray(pose[:2]), _rot(pose[2])
    if isinstance(world, Polygon):  # the anchor (vertex mean) moves by t
        c = world.vertices.mean(axis=0)
        return Polygon(c - t + (world.vertices - c) @ r, mu=world.mu, is_object=world.is_object)
    if isinstance(world, Disc):
        return Disc(tuple(np.asarray(world.centre) - t), world.radius, mu=world.mu,
                    is_object=world.is_object)
    n_w = np.asarray(world.normal)
    n_r = r.T @ n_w
    return Wall(tuple(n_r), (world.offset - n_w @ t) / (n_w @ n_r), mu=world.mu,
                is_object=world.is_object)


def _data(term, n_u, cap=16):
    surf = staircase_surface(term.mesh, jnp.ones(term.mesh.shape), cap)
    k = term.n_pairs
    return {"contact": {"element": surf.element, "local": surf.local, "length": surf.length,
                        "mask": surf.mask, "kappa": jnp.asarray(term.kappa_min),
                        "lam": jnp.zeros((cap, k)), "beta": jnp.zeros((cap, k)),
                        "tangent": jnp.zeros((cap, k, 2)), "u_ref": jnp.zeros(n_u)}}


# World obstacles just above the body's top (y = 2), within dhat of it after a small jitter.
_WORLD = {
    "wall": Wall((0.1, -1.0), -2.06),
    "disc": Disc((2.0, 7.06), 5.0),
    "concave polygon": Polygon(np.array([[0.5, 2.05], [1.5, 2.6], [2.5, 2.07], [3.5, 2.7],
                                         [2.0, 3.5]])),
}


@pytest.mark.parametrize("name", list(_WORLD))
@pytest.mark.parametrize("pose", [(0.3, -0.2, 0.0), (-1.0, 0.5, 0.4),
                                  (2.0, 1.0, -0.9), (0.0, 0.0, 1e-7)])
def test_moving_obstacle_is_the_obstacle_carried_by_its_pose(name, pose):
    """Energy, body gradient, distances and the start check of an obstacle at rest moved by a
    pose equal those of the obstacle placed there (poses across no, small and large rotations
    and translations)."""
    world = _WORLD[name]
    moved = ContactTerm.create(BODY, ContactModel((_rest_of(world, pose),), moving=(0,)), MAT)
    placed = ContactTerm.create(BODY, ContactModel((world,)), MAT)
    u = 0.005 * jax.random.normal(jax.random.PRNGKey(3), (BODY.n_dofs,), jnp.float64)
    u_full = jnp.concatenate([u, jnp.asarray(pose)])
    m = _probe(moved, u_full, _data(moved, BODY.n_dofs + 3))
    p = _probe(placed, u, _data(placed, BODY.n_dofs))
    assert float(p[0]) > 0  # some pair lies within dhat
    np.testing.assert_allclose(float(m[0]), float(p[0]), rtol=1e-10)
    np.testing.assert_allclose(m[1][: BODY.n_dofs], p[1], rtol=1e-9,
                               atol=1e-12 * float(jnp.abs(p[1]).max()))
    np.testing.assert_allclose(float(m[2]), float(p[2]), atol=1e-12)  # min distance
    assert bool(m[3]) == bool(p[3])  # start check
    np.testing.assert_allclose(m[4], p[4], rtol=1e-9, atol=1e-12)  # force on the obstacle


@pytest.mark.parametrize("name", list(_WORLD))
def test_friction_against_a_moving_obstacle_is_that_of_the_placed_one(name):
    """Rough obstacles (mu = 0.4) carried by a rotated pose: the lagged friction state frozen
    at one configuration, then the body slid along them; barrier plus friction energy, its
    gradient and the friction force equal those of the obstacle placed there."""
    pose = (-1.0, 0.5, 0.4)
    world = dataclasses.replace(_WORLD[name], mu=0.4, is_object=True)
    moved = ContactTerm.create(BODY, ContactModel((_rest_of(world, pose),), moving=(0,)), MAT)
    placed = ContactTerm.create(BODY, ContactModel((world,)), MAT)
    u0 = 0.005 * jax.random.normal(jax.random.PRNGKey(4), (BODY.n_dofs,), jnp.float64)
    slide = jnp.tile(jnp.array([0.03, 0.0]), BODY.n_nodes)
    m = _slid(moved, jnp.concatenate([u0, jnp.asarray(pose)]),
              jnp.concatenate([slide, jnp.zeros(3)]), BODY.n_dofs + 3)
    p = _slid(placed, u0, slide, BODY.n_dofs)
    assert float(jnp.linalg.norm(p[2])) > 0  # friction acts
    np.testing.assert_allclose(float(m[0]), float(p[0]), rtol=1e-10)
    np.testing.assert_allclose(m[1][: BODY.n_dofs], p[1], rtol=1e-9,
                               atol=1e-12 * float(jnp.abs(p[1]).max()))
    np.testing.assert_allclose(m[2], p[2], rtol=1e-9, atol=1e-12)


@functools.partial(jax.jit, static_argnums=(0, 3))
def _slid(term, u0, du, n_u):
    data = _data(term, n_u)
    c = dict(data["contact"], u_ref=u0)
    lam, beta, tangent = term.lagged_friction(u0, c)
    data = {"contact": dict(c, lam=lam, beta=beta, tangent=tangent)}
    e, g = jax.value_and_grad(term.energy)(u0 + du, data)
    return e, g, term.outputs(u0 + du, data["contact"])["force_tangential"]


@functools.partial(jax.jit, static_argnums=0)
def _probe(term, u, data):
    c = data["contact"]
    e, g = jax.value_and_grad(term.energy)(u, data)
    return (e, g, term.min_distance(u, c), term.start_check(u, c, jnp.ones(BODY.shape))[0],
            term.outputs(u, c)["force_normal"])


def test_body_pose_blocks_are_the_exact_hessian():
    """The coupling blocks (a moving polygon, a fixed wall and a moving disc) assembled with
    the element blocks equal ``jax.hessian`` of the energy over body DOFs and poses, except
    the pose-pose block (held DOFs, left out)."""
    poly = _rest_of(_WORLD["concave polygon"], (0.2, 0.1, 0.3))
    disc = _rest_of(Disc((4.3, 1.0), 0.25), (0.1, 0.0, 0.2))
    wall = Wall((0.0, 1.0), -0.05)
    term = ContactTerm.create(BODY, ContactModel((poly, wall, disc), moving=(2, 0)), MAT)
    n = BODY.n_dofs
    u = jnp.concatenate([0.005 * jax.random.normal(jax.random.PRNGKey(5), (n,), jnp.float64),
                         jnp.array([0.1, 0.0, 0.2, 0.2, 0.1, 0.3])])
    data = _data(term, n + 6)
    hess = jax.jit(term.element_hessians)(u, data)
    assert isinstance(hess, CoupledHessian)
    dense = np.zeros((n + 6, n + 6))
    edofs = BODY.element_dofs
    for e in range(BODY.n_elements):
        dense[np.ix_(edofs[e], edofs[e])] += np.asarray(hess.elements[e] + hess.contact[e])
    for blk, dofs in zip(np.asarray(hess.pairs), np.asarray(hess.pair_dofs), strict=True):
        np.add.at(dense, (dofs[:, None], dofs[None, :]), blk)
    ref = np.array(jax.jit(jax.hessian(term.energy))(u, data))
    ref[n:, n:] = 0.0
    assert np.abs(ref[:n, n:]).max() > 0  # the poses are coupled
    np.testing.assert_allclose(dense, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


@pytest.mark.parametrize("motion", ["translation", "rotation", "both"])
@pytest.mark.parametrize("reach", [0.2, 1.0, 3.0])
def test_step_filter_stops_a_moving_obstacle_before_impact(motion, reach):
    """A sliver swept through the body in one step (translated down onto the resting body,
    rotated about its centre, or translated down while the body moves up to meet it): the step
    filter's fraction ends before the first contact, found by dense sampling of the path, and
    leaves the pairs apart; ``reach`` scales the step across the impact (short of it, and
    beyond)."""
    sliver = Polygon(np.array([[-1.0, 2.5], [5.0, 2.5], [5.0, 2.55], [-1.0, 2.55]]))
    term = ContactTerm.create(BODY, ContactModel((sliver,), moving=(0,)), MAT)
    n = BODY.n_dofs
    data = _data(term, n + 3)
    step = {"translation": [0.0, -1.5, 0.0], "rotation": [0.0, 0.0, 0.5],
            "both": [0.0, -0.75, 0.0]}[motion]
    body = jnp.tile(jnp.array([0.0, 0.75 if motion == "both" else 0.0]), BODY.n_nodes)
    du = reach * jnp.concatenate([body, jnp.asarray(step)])
    u0 = jnp.zeros(n + 3)
    alpha = float(jax.jit(term.max_step)(u0, du, data))
    ts = np.linspace(0.0, 1.0, 1001)
    apart = np.asarray(jax.jit(jax.vmap(lambda t: term.start_check(
        t * du, data["contact"], jnp.ones(BODY.shape))[0]))(jnp.asarray(ts)))
    hit = ts[np.argmin(apart)] if not np.all(apart) else np.inf
    assert np.isfinite(hit) == (reach >= 1.0)
    assert 0 < alpha <= 1
    assert alpha < hit
    assert float(term.min_distance(alpha * du, data["contact"])) > 0
    if np.isinf(hit):
        assert alpha == 1.0  # clear of the body all along: the full step


def _block_scene(model, W=6.0, H=3.0, h=0.5):
    mesh = StructuredMesh(int(W / h), int(H / h), W, H)
    bottom = mesh.edge_nodes("bottom")
    d = np.zeros(mesh.n_dofs, bool)
    d[2 * bottom] = d[2 * bottom + 1] = True
    pad = np.full(mesh.n_dofs, -1, np.int32)
    pad[2 * bottom] = pad[2 * bottom + 1] = 0
    return mesh, bottom, Scene(mesh, d, pad, 1, MAT, contact=model)


def test_disc_pressed_in_equals_the_block_lifted_onto_it():
    """A rigid disc driven down into a block held at its base, against the same block lifted
    by its base onto the fixed disc (frame invariance): the same contact forces, step by step,
    including a first step of 0.4 mm that starts out of contact and ends 0.3 mm deep (Newton's
    predictor carries the body along with the disc); the base's reaction balances the force on
    the disc."""
    R = 5.0
    disc = Disc((3.0, 3.0 + R + 0.05), R)
    mesh, bottom, moved = _block_scene(ContactModel((disc,), moving=(0,)))
    _, _, lifted = _block_scene(ContactModel((disc,)))
    s = np.array([0.4, 0.5, 0.6])
    poses = np.zeros((3, 1, 3))
    poses[:, 0, 1] = -s
    lift = np.zeros((3, mesh.n_dofs))
    lift[:, 2 * bottom + 1] = s[:, None]
    rho = jnp.ones(mesh.shape)
    h_m = jax.jit(make_simulator(moved))(rho, jnp.zeros((3, mesh.n_dofs)),
                                         pose_path=jnp.asarray(poses))
    h_l = jax.jit(make_simulator(lifted))(rho, jnp.asarray(lift))
    for h in (h_m, h_l):
        assert int(h.status) == NewtonStatus.CONVERGED
        assert np.all(np.asarray(h.contact.min_distance) > 0)
    fy = np.asarray(h_l.contact.force_normal[:, 1])
    assert fy[0] > 0.5
    np.testing.assert_allclose(np.asarray(h_m.contact.force_normal), np.asarray(
        h_l.contact.force_normal), rtol=1e-6, atol=1e-9)
    force = np.asarray(h_m.contact.obstacle_force[:, 0])
    np.testing.assert_allclose(force[:, :2], np.asarray(h_m.reactions[:, 0]), rtol=1e-6,
                               atol=1e-9)
    np.testing.assert_allclose(force[:, :2], np.asarray(h_m.contact.force_normal), rtol=1e-6,
                               atol=1e-9)
    np.testing.assert_allclose(force[:, 2], 0.0, atol=1e-9 * fy.max())  # through the centre
    # The disc moved, not the block: the block's base stays put.
    np.testing.assert_allclose(np.asarray(h_m.u).reshape(-1, 2)[bottom], 0.0)


def test_rolling_disc_drags_the_surface_at_mu_n():
    """A rough roller (mu = 0.5) pressed into a block, then turned about its centre: the
    surface slides at |F_x| = mu N (within 2 %); the moment on the roller opposes the turn and
    equals R times the friction force up to the spread of the contact arc (1 to 1.05); the
    base's reaction balances the force on the roller."""
    R, mu = 5.0, 0.5
    disc = Disc((3.0, 2.0 + R + 0.05), R, mu=mu)
    mesh, _, scene = _block_scene(ContactModel((disc,), moving=(0,)), H=2.0)
    n_press, n_roll = 3, 5
    poses = np.zeros((n_press + n_roll, 1, 3))
    poses[:, 0, 1] = -0.3 * np.minimum(np.arange(1, n_press + n_roll + 1) / n_press, 1.0)
    poses[n_press:, 0, 2] = 0.3 * np.arange(1, n_roll + 1) / n_roll
    h = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape),
                                       jnp.zeros((len(poses), mesh.n_dofs)),
                                       pose_path=jnp.asarray(poses))
    assert int(h.status) == NewtonStatus.CONVERGED
    c = h.contact
    assert np.all(np.asarray(c.min_distance) > 0)
    n_force = np.asarray(c.force_normal[:, 1])
    t_force = np.asarray(c.force_tangential)
    ratio = np.abs(t_force[:, 0]) / n_force
    assert np.all(ratio[:n_press] < 1e-6)  # pressing only: symmetric
    np.testing.assert_allclose(ratio[-3:], mu, rtol=2e-2)
    moment = np.asarray(c.obstacle_force[:, 0, 2])
    lever = -moment[-3:] / (R * np.linalg.norm(t_force[-3:], axis=1))
    assert np.all((1.0 <= lever) & (lever <= 1.05)), lever
    np.testing.assert_allclose(np.asarray(c.obstacle_force[:, 0, :2]),
                               np.asarray(h.reactions[:, 0]), rtol=1e-6, atol=1e-9)


def test_wall_striking_a_free_block_gives_it_the_impulse():
    """Newmark dynamics: a rigid wall driven at 200 mm/s into a free block (no support, no
    gravity). The block's momentum at the end equals the impulse the wall gave it (the
    trapezoid rule of the contact force, which average-acceleration Newmark conserves)."""
    mesh = StructuredMesh(4, 2, 4.0, 2.0, x0=0.1)
    mat = Material(E=1.5, nu=0.45, thickness=1.0, density=1.1e-9)
    wall = Wall((1.0, 0.0), 0.0)  # x = 0, the block to its right
    n_steps, dt = 12, 2e-4
    scene = Scene(mesh, np.zeros(mesh.n_dofs, bool), np.full(mesh.n_dofs, -1, np.int32), 0,
                  mat, inertia=True, dt=dt, contact=ContactModel((wall,), moving=(0,)))
    poses = np.zeros((n_steps, 1, 3))
    poses[:, 0, 0] = 200.0 * dt * np.arange(1, n_steps + 1)
    h = jax.jit(make_simulator(scene))(jnp.ones(mesh.shape),
                                       jnp.zeros((n_steps, mesh.n_dofs)),
                                       pose_path=jnp.asarray(poses))
    assert int(h.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(h.contact.min_distance) > 0)
    mass = np.asarray(ElasticTerm.create(mesh, mat).lumped_mass({"densities": jnp.ones(
        mesh.shape)}))
    momentum = float(np.sum(mass[0::2] * np.asarray(h.v)[0::2]))
    f_on_body = -np.concatenate([[0.0], np.asarray(h.contact.obstacle_force[:, 0, 0])])
    impulse = float(np.sum(0.5 * (f_on_body[1:] + f_on_body[:-1])) * dt)
    assert impulse > 0
    np.testing.assert_allclose(momentum, impulse, rtol=1e-6)


@pytest.mark.parametrize("moving", [(1,), (0, 0), (-1,)])
def test_moving_must_name_distinct_obstacles(moving):
    with pytest.raises(ValueError, match="moving"):
        ContactModel((Wall(),), moving=moving)


def test_pose_path_is_checked():
    mesh, _, scene = _block_scene(ContactModel((Disc((3.0, 9.0), 5.0),), moving=(0,)))
    _, _, fixed = _block_scene(ContactModel((Disc((3.0, 9.0), 5.0),)))
    rho, path = jnp.ones(mesh.shape), jnp.zeros((2, mesh.n_dofs))
    with pytest.raises(ValueError, match="pose_path"):
        make_simulator(scene)(rho, path)
    with pytest.raises(ValueError, match="pose_path"):
        make_simulator(scene)(rho, path, pose_path=jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="pose_path"):
        make_simulator(fixed)(rho, path, pose_path=jnp.zeros((2, 1, 3)))


def test_moving_obstacles_beside_a_soft_object():
    """The full layout ``u = [body, soft object, two poses]``: a block pressed by its top pad
    onto a soft half-disc while a rigid disc is driven into its side and a far wall moves too.
    Equilibrium of the block (the pad's reaction is the force on the soft object plus the force
    on the moving disc) and the soft object's own history check the DOF offsets of every
    part."""
    from fem_jax.contact.soft import SoftDisc

    mesh = StructuredMesh(8, 4, 4.0, 2.0, -2.0, 0.0)
    soft = SoftDisc((0.0, -3.025), 3.0, Material(E=0.5, nu=0.45, thickness=1.0), n_radial=4)
    side = Disc((2.0 + 1.0 + 0.025, 1.0), 1.0)
    far = Wall((-1.0, 0.0), -20.0)  # x = 20, never reached
    model = ContactModel((far, side), soft=soft, moving=(1, 0))
    n = 4
    tr = np.zeros((n, 1, 2))
    tr[:, 0, 1] = -0.1 * np.arange(1, n + 1)
    dirichlet, pad, path = pad_dirichlet(mesh, [mesh.edge_nodes("top")], tr)
    poses = np.zeros((n, 2, 3))
    poses[:, 0, 0] = -0.04 * np.arange(1, n + 1)  # the side disc moves in along -x
    poses[:, 1, 1] = 0.5 * np.arange(1, n + 1)  # the far wall slides along itself
    h = jax.jit(make_simulator(Scene(mesh, dirichlet, pad, 1, MAT, contact=model)))(
        jnp.ones(mesh.shape), jnp.asarray(path), pose_path=jnp.asarray(poses))
    assert int(h.status) == NewtonStatus.CONVERGED
    c = h.contact
    assert np.all(np.asarray(c.min_distance) > 0)
    on_disc = np.asarray(c.obstacle_force[:, 0, :2])
    assert on_disc[-1, 0] > 1e-3  # the body pushes back on the disc, along +x
    np.testing.assert_allclose(np.asarray(c.obstacle_force[:, 1]), 0.0, atol=1e-12)
    total = np.asarray(c.force_normal + c.force_tangential)  # soft object + side disc
    np.testing.assert_allclose(np.asarray(h.reactions[:, 0]), total, rtol=1e-6, atol=1e-8)
    assert np.all(np.asarray(c.object_energy)[1:] > 0)
    assert np.asarray(c.object_u).shape == (soft.mesh.n_dofs,)
