"""Hard contact cases: a status, finite outputs, no NaN, nothing interpenetrates."""

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax.contact import ContactModel, Disc, Polygon, Wall
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonStatus
from fem_jax.simulate import Scene, make_simulator, pad_dirichlet

MAT = Material(E=1.5, nu=0.45, thickness=20.0)


def _run(mesh, rho, pads, translations, obstacles, **model):
    dirichlet, pad, path = pad_dirichlet(mesh, pads, translations)
    scene = Scene(mesh, dirichlet, pad, len(pads), MAT,
                  contact=ContactModel(tuple(obstacles), **model))
    h = jax.jit(make_simulator(scene))(jnp.asarray(rho), jnp.asarray(path))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(h))
    return h


def _ramp(n, *targets):
    """``[n, n_pads, 2]`` linear ramps from 0 to each pad's ``(dx, dy)``."""
    s = np.arange(1, n + 1)[:, None, None] / n
    return s * np.asarray(targets, float)[None]


def test_thin_beam_squeezed_on_pin():
    """A one-element (0.5 mm) beam clamped at its left end, its right end pushed 2 mm down
    over the 1.5 mm rigid pin (frictional), the symmetry wall 0.2 mm below the pushed end."""
    mesh = StructuredMesh(24, 8, 12.0, 4.0)
    rho = np.zeros(mesh.shape)
    rho[5, :] = 1.0  # y in [2.5, 3.0]
    left = mesh.nodes_in_box(0.0, 0.5, 2.5, 3.0)
    right = mesh.nodes_in_box(11.5, 12.0, 2.5, 3.0)
    pin = Disc((7.0, 2.5 - 0.75 - 0.03), 0.75, mu=0.5)
    h = _run(mesh, rho, [left, right], _ramp(8, (0, 0), (0, -2.0)),
             [pin, Wall((0.0, 1.0), 0.3)])
    assert int(h.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(h.contact.min_distance) > 0)
    assert float(h.contact.force_normal[-1, 1]) < -0.05  # the beam presses on the pin


def test_comb_of_ribs_on_disc():
    """Six one-element ribs hanging from a band, pressed onto a disc: many simultaneous
    contacts, each rib tip sliding along the curved surface."""
    mesh = StructuredMesh(24, 8, 12.0, 4.0)
    rho = np.zeros(mesh.shape)
    rho[6:, :] = 1.0
    rho[:6, 1::4] = 1.0
    top = mesh.edge_nodes("top")
    # The two ribs next to the centre start 0.02 mm from the disc, the outer ones 0.19 and
    # 0.56 mm away.
    disc = Disc((5.75, -np.sqrt(20.02 ** 2 - 0.75 ** 2)), 20.0, mu=0.3)
    h = _run(mesh, rho, [top], _ramp(6, (0, -0.6)), [disc], capacity=300)
    assert int(h.contact.segments) > 112  # more than the default capacity of this mesh
    assert int(h.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(h.contact.min_distance) > 0)
    # At least four ribs carry load at the end (each tip is 0.5 mm wide).
    assert float(h.contact.length[-1]) >= 4 * 0.5 - 1e-9


def test_single_corner_on_polygon_apex():
    """A block lowered onto the apex of a rigid triangle: a single polygon vertex against the
    middle of one boundary segment (vertex-segment pairs only), then its corner onto a disc."""
    mesh = StructuredMesh(8, 4, 4.0, 2.0)
    tri = Polygon(np.array([[1.0, -2.0], [3.0, -2.0], [2.1, -0.05]]))
    top = mesh.edge_nodes("top")
    h = _run(mesh, np.ones(mesh.shape), [top], _ramp(5, (0, -0.3)), [tri])
    assert int(h.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(h.contact.min_distance) > 0)
    assert float(h.contact.force_normal[-1, 1]) < 0
    # Polygon distances are unsigned: check penetration directly, the apex stays below the
    # deformed bottom edge (piecewise linear between its nodes).
    x = mesh.coords + np.asarray(h.u).reshape(-1, 2)
    bottom = x[mesh.edge_nodes("bottom")]
    assert 2.1 > bottom[0, 0] and -0.05 < np.interp(2.1, bottom[:, 0], bottom[:, 1])
    corner = Disc((-1.0 - 0.02 / np.sqrt(2), -1.0 - 0.02 / np.sqrt(2)), np.sqrt(2.0))
    h = _run(mesh, np.ones(mesh.shape), [top], _ramp(5, (0.1, -0.3)), [corner])
    assert int(h.status) == NewtonStatus.CONVERGED
    assert np.all(np.asarray(h.contact.min_distance) > 0)
    f = np.asarray(h.contact.force_normal[-1])
    assert f[0] < 0 and f[1] < 0  # pushed along the corner's diagonal
