import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

from pdns_jax.design.descriptors import (
    DEFAULT_DESCRIPTOR,
    REGISTRY,
    DescriptorInput,
    descriptor,
    register,
)
from pdns_jax.design.graph import Graph

ALL = tuple(REGISTRY)


def make_input(adj, kept=None, rho=None, seed=0):
    n = adj.shape[0]
    kept = np.ones(n, bool) if kept is None else kept
    adj = adj & kept[:, None] & kept[None, :]
    nodes = np.random.default_rng(seed).uniform(size=(n, 4))
    graph = Graph(jnp.asarray(adj), jnp.asarray(kept), jnp.zeros((n, n)), jnp.asarray(nodes[:, :2]))
    rho = jnp.zeros((8, 12)) if rho is None else jnp.asarray(rho)
    return DescriptorInput(jnp.asarray(nodes), graph, rho)


def random_graph(n, p, seed):
    g = nx.gnp_random_graph(n, p, seed=seed)
    return nx.to_numpy_array(g, dtype=bool)


def value(name, inp):
    return float(descriptor(inp, (name,))[0])


@pytest.mark.parametrize("seed", range(8))
def test_graph_features_match_networkx(seed):
    n_max = 16
    rng = np.random.default_rng(seed)
    kept = rng.uniform(size=n_max) < 0.8
    adj = random_graph(n_max, rng.uniform(0.15, 0.6), seed)
    inp = make_input(adj, kept)
    g = nx.from_numpy_array(np.asarray(inp.graph.adjacency).astype(int))
    g = g.subgraph(np.nonzero(kept)[0])
    n = g.number_of_nodes()
    assert value("edge_density", inp) == pytest.approx(nx.density(g))
    assert value("clustering", inp) == pytest.approx(nx.average_clustering(g))
    r = nx.degree_assortativity_coefficient(g)
    if np.isfinite(r):
        assert value("assortativity", inp) == pytest.approx((r + 1) / 2)
    hist = np.array(nx.degree_histogram(g), float) / n
    entropy = -np.sum(hist[hist > 0] * np.log(hist[hist > 0]))
    assert value("degree_entropy", inp) == pytest.approx(entropy / np.log(n_max))
    lam2 = np.sort(nx.laplacian_spectrum(g))[1]
    assert value("algebraic_connectivity", inp) == pytest.approx(max(lam2, 0) / n, abs=1e-9)
    assert value("relative_size", inp) == pytest.approx(n / n_max)


def degenerate_graphs():
    n = 10
    empty = np.zeros((n, n), bool)
    one = empty.copy()
    one[0, 1] = one[1, 0] = True
    star = empty.copy()
    star[0, 1:] = star[1:, 0] = True
    complete = ~np.eye(n, dtype=bool)
    return {"no edges": empty, "one edge": one, "star": star, "complete": complete}


@pytest.mark.parametrize("name", list(degenerate_graphs()))
def test_degenerate_graphs_give_finite_bounded_values(name):
    adj = degenerate_graphs()[name]
    for kept in [np.ones(10, bool), np.arange(10) < 2, np.zeros(10, bool)]:
        d = np.asarray(descriptor(make_input(adj, kept), ALL))
        assert np.isfinite(d).all() and (d >= 0).all() and (d <= 1).all(), (name, d)
        grads = jax.grad(lambda nodes, k=kept: descriptor(
            make_input(adj, k)._replace(nodes=nodes), ALL).sum())(make_input(adj, kept).nodes)
        assert np.isfinite(np.asarray(grads)).all()


def test_known_values_of_degenerate_graphs():
    graphs = degenerate_graphs()
    complete = make_input(graphs["complete"])
    assert value("edge_density", complete) == pytest.approx(1.0)
    assert value("clustering", complete) == pytest.approx(1.0)
    assert value("algebraic_connectivity", complete) == pytest.approx(1.0)
    assert value("degree_entropy", complete) == pytest.approx(0.0)
    star = make_input(graphs["star"])
    assert value("assortativity", star) == pytest.approx(0.0)  # r = -1 for a star
    assert value("clustering", star) == pytest.approx(0.0)
    assert value("algebraic_connectivity", star) == pytest.approx(1 / 10)
    assert value("assortativity", make_input(graphs["no edges"])) == 0.5


def test_geometry_features():
    yy, xx = np.mgrid[0:60, 0:60] + 0.5
    # An anti-aliased disc of radius 15 elements (as the rasteriser would give it).
    disc = np.clip(15.5 - np.hypot(xx - 40, yy - 25), 0.0, 1.0)
    inp = make_input(np.zeros((4, 4), bool), rho=disc)
    assert value("volume_fraction", inp) == pytest.approx(np.pi * 15**2 / 3600, rel=0.02)
    assert value("compactness", inp) == pytest.approx(1.0, abs=0.05)
    assert value("geometric_centroid_x", inp) == pytest.approx(40 / 60, abs=1e-3)
    assert value("geometric_centroid_y", inp) == pytest.approx(25 / 60, abs=1e-3)
    strip = np.zeros((60, 60))
    strip[30, :] = 1.0
    assert value("compactness", make_input(np.zeros((4, 4), bool), rho=strip)) < 0.1


def test_node_features_use_kept_nodes_only():
    adj = np.zeros((4, 4), bool)
    inp = make_input(adj, kept=np.array([True, True, False, False]))
    nodes = np.asarray(inp.nodes)
    assert value("centroid_x", inp) == pytest.approx(nodes[:2, 0].mean())
    assert value("mean_thickness", inp) == pytest.approx(nodes[:2, 3].mean())
    spread = np.sqrt(np.mean(np.sum((nodes[:2, :2] - nodes[:2, :2].mean(0)) ** 2, 1)) / 0.5)
    assert value("spread", inp) == pytest.approx(spread)


def test_default_descriptor_is_ten_dimensional_and_vmaps():
    assert len(DEFAULT_DESCRIPTOR) == 10
    adj = np.stack([random_graph(12, 0.3, s) for s in range(5)])
    inputs = [make_input(a, seed=s) for s, a in enumerate(adj)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *inputs)
    d = jax.jit(jax.vmap(descriptor))(batch)
    assert d.shape == (5, 10)
    np.testing.assert_allclose(d[3], descriptor(inputs[3]))


def test_unknown_feature_and_missing_density_raise():
    inp = make_input(np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="unknown descriptor feature"):
        descriptor(inp, ("centroid_x", "nope"))
    with pytest.raises(ValueError, match="need rho"):
        descriptor(inp._replace(rho=None), ("volume_fraction",))
    with pytest.raises(ValueError, match="already registered"):
        register("spread", group="node-spatial")(lambda inp: 0.0)
