"""Pair weights against the disc and the wall: each length of the boundary counted once,
wherever the closest point falls (inside a segment, at a node, at a corner), swept across
those places."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fem_jax.contact import Disc, Wall, barrier
from fem_jax.contact.obstacles import facing

H = 0.25  # element size (mm)
DHAT = 0.05 * H


def _face_with_corners(n=8):
    """A flat top face of ``n`` segments on y = 0 from x = 0, with a side edge going down
    from each end (the corners of a block): segments ``[m, 2, 2]``, rest lengths ``[m]``."""
    x = np.arange(n + 1) * H
    top = np.stack([np.stack([x[:-1], np.zeros(n)], 1), np.stack([x[1:], np.zeros(n)], 1)], 1)
    left = np.array([[[0.0, -H], [0.0, 0.0]]])
    right = np.array([[[n * H, 0.0], [n * H, -H]]])
    seg = np.concatenate([left, top, right])
    return jnp.asarray(seg), jnp.full(seg.shape[0], H)


def _node_weights(obstacle, seg, length):
    """Weights carried at each node ``x`` (mm) of the face and the rest, over all pairs:
    ``(nodes [k], weights [k], inside)``, ``inside`` the weight of pairs whose point lies
    strictly inside a segment."""
    w = jax.vmap(lambda s, L: obstacle.weights(s[0], s[1], L, DHAT))(seg, length)
    beta, _ = jax.vmap(lambda s: obstacle.frames(s[0], s[1]))(seg)
    w, beta, seg = np.asarray(w), np.asarray(beta), np.asarray(seg)
    at = {}
    inside = 0.0
    for s, ws, bs in zip(seg, w, beta, strict=True):
        for wk, bk in zip(ws, bs, strict=True):
            if 0.0 < bk < 1.0:
                inside += wk
                continue
            key = tuple(np.round(s[int(bk)], 9))
            at[key] = at.get(key, 0.0) + wk
    nodes = sorted(at)
    return np.asarray(nodes), np.asarray([at[k] for k in nodes]), inside


@pytest.mark.parametrize("gap", [0.2, 0.9, 1.1])
@pytest.mark.parametrize("xc", [-0.6, -0.2, 0.0, 0.1, 0.5, 1.0, 1.37, 1.5, 2.0, 2.3])
def test_large_disc_weighs_the_nodes_by_the_trapezoid_rule(xc, gap):
    """A large disc (R = 200 mm) over the face with its centre anywhere along it (beyond the
    corner, at the corner, at a node, inside a segment; in units of the face length 2 mm):
    the face's nodes carry the trapezoid rule's weights (h/2 at the corners, h between), the
    side edges no more than their length projected on the disc's tangent (under 1 % of h,
    they stand within 0.8 degrees of its normal), nothing stays inside a segment. The old
    weighting put a segment's whole length on its end nearest the disc and a side edge's
    whole length on the corner: 2.5 h there."""
    seg, length = _face_with_corners()
    R = 200.0
    disc = Disc((xc, R + gap * DHAT), R)
    nodes, w, inside = _node_weights(disc, seg, length)
    top = nodes[:, 1] == 0.0
    expect = np.where((nodes[top, 0] == 0.0) | (nodes[top, 0] == 2.0), 0.5 * H, H)
    np.testing.assert_allclose(w[top], expect, atol=2e-3 * H)
    assert np.all(w[~top] < 1e-2 * H)  # the side edges' far nodes
    assert inside < 1e-3 * H
    np.testing.assert_allclose(w.sum() + inside, 2.0, rtol=2e-3)


@pytest.mark.parametrize("xc", [0.125, 0.3, 0.375, 0.4, 0.5])
def test_small_disc_between_two_nodes_is_held_inside_the_segment(xc):
    """A pin (R = 0.15 mm, smaller than the element) over the face between two nodes, its
    lowest point 0.5 dhat above: where the segment's inside comes dhat closer than its nearer
    end the closest point carries the segment's weight, nearer the nodes the weight moves to
    them; the segment's total stays its length."""
    seg, length = _face_with_corners()
    disc = Disc((xc, 0.15 + 0.5 * DHAT), 0.15)
    w = np.asarray(jax.vmap(lambda s, L: disc.weights(s[0], s[1], L, DHAT))(seg, length))
    d = np.asarray(jax.vmap(lambda s: disc.distances(s[0], s[1]))(seg))
    i = 1 + int(xc // H)  # the segment under the centre (after the left side edge)
    dip = min(d[i, 1], d[i, 2]) - d[i, 0]
    if dip >= DHAT:
        np.testing.assert_allclose(w[i], [H, 0.0, 0.0], atol=1e-12)
    else:
        assert 0.0 <= w[i, 0] < H and w[i, 1] > 0 and w[i, 2] > 0
    np.testing.assert_allclose(w[i].sum(), H, rtol=1e-12)


def test_disc_barrier_is_smooth_as_the_closest_point_passes_a_node():
    """The barrier of the face under a disc as a function of the disc centre's x, swept
    across a node (where a segment's closest point reaches its end, and where the dip of a
    segment's inside crosses 0 and dhat, the weights' switches): its derivative has no jump,
    so the largest change between neighbouring samples halves when the sampling step does."""
    seg, length = _face_with_corners()

    def energy(xc, R):  # the face moved by -xc under a disc centred at x = 0
        disc = Disc((0.0, R + 0.5 * DHAT), R)

        def one(s, L):
            pa, pb = s[0] - jnp.stack([xc, 0.0]), s[1] - jnp.stack([xc, 0.0])
            x = disc.sq_distances(pa, pb)
            return jnp.sum(disc.weights(pa, pb, L, DHAT) * barrier(x, DHAT ** 2))

        return jnp.sum(jax.vmap(one)(seg, length))

    for R in (200.0, 0.3, 0.15):
        jumps = []
        for n in (401, 801):
            xs = jnp.linspace(0.5 - 0.5 * H, 0.5 + 0.5 * H, n)
            g = np.asarray(jax.vmap(jax.grad(energy), (0, None))(xs, R))
            assert np.all(np.isfinite(g))
            jumps.append(np.abs(np.diff(g)).max())
        assert jumps[0] > 1.8 * jumps[1], (R, jumps)


@pytest.mark.parametrize("tilt", [0.0, 0.01, 0.2])
def test_wall_weighs_the_nodes_by_the_trapezoid_rule(tilt):
    """A wall along the face (also slightly and clearly tilted): the face's nodes carry
    h/2 and h (times the cosine of the tilt), the side edges standing on it nothing beyond
    the smoothing of their near-zero cosine."""
    seg, length = _face_with_corners()
    n = (np.sin(tilt), -np.cos(tilt))  # admissible side below
    wall = Wall(n, -0.01)
    nodes, w, inside = _node_weights(wall, seg, length)
    top = nodes[:, 1] == 0.0
    expect = np.where((nodes[top, 0] == 0.0) | (nodes[top, 0] == 2.0), 0.5 * H, H)
    cos = float(facing(jnp.array([1.0, 0.0]), jnp.asarray(n)))
    np.testing.assert_allclose(cos, np.cos(tilt), rtol=2e-3)
    side = float(facing(jnp.array([0.0, 1.0]), jnp.asarray(n)))
    np.testing.assert_allclose(w[top], expect * cos + np.where(expect < H, 0.5 * H * side, 0.0),
                               rtol=1e-9)
    assert side <= np.sin(tilt) + 1e-12 and inside == 0.0


def test_facing_is_the_projected_share():
    """|cos| of the angle to the obstacle's tangent: exactly 1 along the tangent and 0 along
    the normal, within 0.4 % from 30 degrees off the normal, never above |cos|; twice
    differentiable through the normal direction."""
    normal = jnp.array([0.0, 1.0])
    for deg, rtol in ((0.0, 0.0), (10.0, 1e-4), (30.0, 1e-3), (45.0, 2e-3), (60.0, 4e-3),
                      (80.0, 0.05), (89.0, 1.0)):
        a = np.radians(deg)
        share = float(facing(jnp.array([np.cos(a), np.sin(a)]) * 0.3, normal))
        np.testing.assert_allclose(share, np.cos(a), rtol=rtol, atol=1e-15)
        assert share <= np.cos(a) + 1e-15
    assert float(facing(jnp.array([1.0, 0.0]), normal)) == 1.0
    assert float(facing(jnp.array([0.0, 2.0]), normal)) == 0.0
    second = jax.grad(jax.grad(lambda a: facing(jnp.array([jnp.sin(a), jnp.cos(a)]), normal)))
    values = np.asarray(jax.vmap(second)(jnp.linspace(-0.01, 0.01, 21)))
    assert np.all(np.isfinite(values)) and np.all(np.abs(np.diff(values)) < 0.2 * np.abs(
        values).max())
