import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

import pdns_jax
from pdns_jax.design.genotype import DesignSpace, random_population
from pdns_jax.design.graph import adjacency, decode_graph, edge_thickness, reachable

BOUNDS = (0.0, 50.0, -18.0, 8.0)


def brute_force_adjacency(nodes, alive, d_max, extent):
    """The SPEC edge rule written out pair by pair (independent of the vectorised kernel)."""
    n = nodes.shape[0]
    width, height = extent
    diag = np.hypot(width, height)
    adj = np.zeros((n, n), bool)
    for i in range(n):
        for j in range(n):
            if i == j or not (alive[i] and alive[j]):
                continue
            dx, dy = (nodes[i, :2] - nodes[j, :2]) * (width, height)
            dist = np.hypot(dx, dy)
            adj[i, j] = (dist / diag + nodes[i, 2] * nodes[j, 2]) / d_max < 1.0
    return adj


@pytest.mark.parametrize("d_max", [0.1, 0.3, 1.0])
def test_adjacency_matches_brute_force(d_max):
    rng = np.random.default_rng(1)
    for _ in range(10):
        nodes = rng.uniform(size=(20, 4))
        alive = rng.uniform(size=20) < 0.7
        got = np.asarray(pdns_jax.adjacency(nodes, alive, d_max=d_max, extent=(50.0, 26.0)))
        np.testing.assert_array_equal(got, brute_force_adjacency(nodes, alive, d_max, (50.0, 26.0)))
        assert (got == got.T).all() and not got.diagonal().any()


def test_adjacency_is_jittable_and_vmappable():
    nodes = jax.random.uniform(jax.random.key(0), (5, 16, 4))
    alive = jnp.ones((5, 16), bool)
    f = jax.jit(jax.vmap(lambda n, a: adjacency(n, a, d_max=0.4, extent=(2.0, 1.0))))
    batched = np.asarray(f(nodes, alive))
    for p in range(5):
        expected = brute_force_adjacency(np.asarray(nodes[p]), np.ones(16, bool), 0.4, (2.0, 1.0))
        np.testing.assert_array_equal(batched[p], expected)


def test_dead_nodes_never_connect():
    nodes = np.full((4, 4), 0.5)  # all at one point, zero distance: every alive pair connects
    nodes[:, 2] = 0.0
    alive = np.array([True, False, True, True])
    adj = np.asarray(adjacency(nodes, alive, d_max=0.5))
    assert not adj[1].any() and not adj[:, 1].any()
    assert adj[0, 2] and adj[2, 3]


@pytest.mark.parametrize("d_max", [0.0, -0.1, 1.5])
def test_bad_d_max_raises(d_max):
    with pytest.raises(ValueError, match="d_max"):
        adjacency(np.zeros((3, 4)), np.ones(3, bool), d_max=d_max)
    with pytest.raises(ValueError, match="d_max"):
        DesignSpace(n_max=4, d_max=d_max)


def test_pruning_keeps_exactly_the_components_of_the_fixed_nodes():
    space = DesignSpace.with_fixed_points(24, BOUNDS, [(0.0, 8.0), (0.0, -6.0)], d_max=0.25)
    pop = random_population(jax.random.key(2), space, 20, 14)
    decode = jax.jit(jax.vmap(lambda n, a: decode_graph(n, a, space)))
    graphs = decode(pop.nodes, pop.alive)
    n_pruned = 0
    for p in range(20):
        raw = brute_force_adjacency(
            np.asarray(pop.nodes[p]), np.asarray(pop.alive[p]), space.d_max, space.extent
        )
        g = nx.from_numpy_array(raw.astype(int))
        keep = set(nx.node_connected_component(g, 0)) | set(nx.node_connected_component(g, 1))
        kept = np.asarray(graphs.kept[p])
        np.testing.assert_array_equal(np.nonzero(kept)[0], sorted(keep))
        expected = raw & kept[:, None] & kept[None, :]
        np.testing.assert_array_equal(np.asarray(graphs.adjacency[p]), expected)
        n_pruned += int(np.asarray(pop.alive[p]).sum() - kept.sum())
    assert n_pruned > 0  # the sample does exercise pruning


def test_reachable_on_a_chain_and_isolated_seed():
    adj = np.zeros((6, 6), bool)
    for i, j in [(0, 1), (1, 2), (3, 4)]:
        adj[i, j] = adj[j, i] = True
    seeds = np.array([True, False, False, False, False, True])
    np.testing.assert_array_equal(reachable(jnp.asarray(adj), seeds), [1, 1, 1, 0, 0, 1])


def test_edge_thickness_is_mean_of_end_nodes():
    nodes = np.zeros((3, 4))
    nodes[:, 3] = [0.2, 0.6, 1.0]
    th = np.asarray(edge_thickness(nodes, th_max=4.0))
    np.testing.assert_allclose(th[0, 1], 1.6)
    np.testing.assert_allclose(th[1, 2], 3.2)
    space = DesignSpace(n_max=3, d_max=1.0, th_max=4.0)
    g = decode_graph(jnp.asarray(nodes), jnp.ones(3, bool), space)
    np.testing.assert_allclose(np.asarray(g.thickness), np.where(np.asarray(g.adjacency), th, 0))
