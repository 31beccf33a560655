import jax
import numpy as np
import pytest

from pdns_jax.design.genotype import DesignSpace, Population, random_population, validate_population


@pytest.fixture
def space():
    return DesignSpace.with_fixed_points(
        12, (0.0, 50.0, -18.0, 8.0), [(0.0, 8.0), (0.0, -6.0)], d_max=0.3, th_max=2.0
    )


def test_random_population_shapes_and_fixed(space):
    pop = random_population(jax.random.key(0), space, 7, 5)
    assert pop.nodes.shape == (7, 12, 4) and pop.alive.shape == (7, 12)
    assert pop.nodes.dtype == np.float64 and pop.alive.dtype == bool
    np.testing.assert_array_equal(pop.alive.sum(axis=1), 2 + 5)
    np.testing.assert_allclose(pop.nodes[:, :2], np.broadcast_to(space.fixed_array(), (7, 2, 4)))
    np.testing.assert_allclose(space.to_physical(pop.nodes[0, :2, :2]), [[0, 8], [0, -6]])
    assert (pop.nodes >= 0).all() and (pop.nodes <= 1).all()
    # alive free rows are not always the same ones
    assert len({tuple(a) for a in np.asarray(pop.alive)}) > 1
    validate_population(pop, space)


def test_same_key_same_population(space):
    a = random_population(jax.random.key(3), space, 4, 3)
    b = random_population(jax.random.key(3), space, 4, 3)
    np.testing.assert_array_equal(a.nodes, b.nodes)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda n, a: (n[:, :5], a[:, :5]), "shape"),
        (lambda n, a: (n.at[1, 4, 2].set(1.5), a), r"\[0, 1\]"),
        (lambda n, a: (n.at[0, 3, 0].set(np.nan), a), "non-finite"),
        (lambda n, a: (n, a.astype(int)), "bool"),
        (lambda n, a: (n, a[:, :3]), "alive must have shape"),
        (lambda n, a: (n, a.at[0, 0].set(False)), "must be alive"),
        (lambda n, a: (n.at[0, 1, 0].set(0.3), a), "differ"),
    ],
)
def test_validation_names_the_problem(space, mutate, message):
    pop = random_population(jax.random.key(1), space, 3, 4)
    nodes, alive = mutate(pop.nodes, pop.alive)
    with pytest.raises(ValueError, match=message):
        validate_population(Population(nodes, alive), space)


@pytest.mark.parametrize(
    "kwargs",
    [dict(n_max=1), dict(n_max=8, d_max=0.0), dict(n_max=8, d_max=1.2), dict(n_max=8, th_max=0),
     dict(n_max=8, bounds=(0, 0, 0, 1)), dict(n_max=2, fixed_genes=((0, 0, 0, 0),) * 2)],
)
def test_bad_design_space(kwargs):
    with pytest.raises(ValueError):
        DesignSpace(**kwargs)


def test_bad_init_arguments(space):
    with pytest.raises(ValueError, match="n_alive"):
        random_population(jax.random.key(0), space, 3, 11)
    with pytest.raises(ValueError, match="pop_size"):
        random_population(jax.random.key(0), space, 0, 3)
    with pytest.raises(ValueError, match="outside bounds"):
        DesignSpace.with_fixed_points(8, (0, 1, 0, 1), [(2.0, 0.5)])


@pytest.mark.parametrize("n_alive, n_chains", [(20, 3), (9, 1), (16, 2)])
def test_chain_population_links_the_boundary_nodes(n_alive, n_chains):
    """Chains on the MBB design space (load corner to roller): valid genotypes with the fixed
    rows in place; every design's graph links both boundary nodes (against about half of the
    uniform designs), and a chain is a chain: each node links to few others, not to all in
    reach."""
    from pdns_jax.design.genotype import chain_population
    from pdns_jax.design.graph import decode_graph, reachable
    from pdns_jax.runtime import config as config_lib
    from pdns_jax.tasks import make_task

    task = make_task(config_lib.load("configs/mbb.toml", []))
    space = task.space
    pop = chain_population(jax.random.key(1), space, 16, n_alive, n_chains)
    validate_population(pop, space)
    np.testing.assert_array_equal(pop.alive.sum(axis=1), space.n_fixed + n_alive)

    @jax.jit
    @jax.vmap
    def linked(nodes, alive):
        g = decode_graph(nodes, alive, space)
        seeds = jax.numpy.arange(space.n_max) == 0
        return reachable(g.adjacency, seeds)[1], g.adjacency.sum(1)

    ok, degree = (np.asarray(x) for x in linked(pop.nodes, pop.alive))
    assert ok.all()
    assert np.median(degree[np.asarray(pop.alive)]) <= 6
    uniform = random_population(jax.random.key(1), space, 16, n_alive)
    assert np.asarray(linked(uniform.nodes, uniform.alive)[0]).sum() < 16


def test_chain_population_needs_two_boundary_nodes():
    from pdns_jax.design.genotype import chain_population

    one = DesignSpace.with_fixed_points(8, (0.0, 10.0, 0.0, 10.0), [(0.0, 0.0)])
    with pytest.raises(ValueError, match="boundary"):
        chain_population(jax.random.key(0), one, 4, 3)


@pytest.mark.parametrize("n_alive", [1, 6, 10])
def test_path_population_spaces_nodes_evenly_along_the_given_polyline(space, n_alive):
    """One chain from F (0, 8) through the bends (30, 8) and (30, -6) to S (0, -6), a 74 mm
    polyline: node k lies at arc length (k + 1) 74 / (n + 1) on it (within the 0.005 jitter of
    the gene coordinates), its distance weight is sqrt(d_max - 1.5 spacing / L) (0 for a spacing
    too long to link: n = 1), the ends'
    weights are divided by the boundary node's, and the dead rows are uniform ones."""
    from pdns_jax.design.genotype import path_population

    ways = (np.array([[30.0, 8.0], [30.0, -6.0]]) - [0.0, -18.0]) / [50.0, 26.0]
    pop = path_population(jax.random.key(2), space, np.zeros((3, 1, 2), int) + [0, 1],
                          np.broadcast_to(ways, (3, 1, 2, 2)), n_alive)
    validate_population(pop, space)
    np.testing.assert_array_equal(pop.alive.sum(axis=1), space.n_fixed + n_alive)
    length, diag = 74.0, np.hypot(50.0, 26.0)
    s = (np.arange(n_alive) + 1) * length / (n_alive + 1)
    expected = np.where(s[:, None] <= 30, np.c_[s, np.full(n_alive, 8.0)], np.where(
        s[:, None] <= 44, np.c_[np.full(n_alive, 30.0), 8.0 - (s - 30)],
        np.c_[30.0 - (s - 44), np.full(n_alive, -6.0)]))
    slack = np.clip(space.d_max - 1.5 * length / (n_alive + 1) / diag, 0.0, 1.0)
    for d in range(3):
        rows = np.flatnonzero(np.asarray(pop.alive[d]))[space.n_fixed:]
        genes = np.asarray(pop.nodes[d, rows])
        xy = np.asarray(space.to_physical(genes[:, :2]))
        err = np.abs(xy - expected) / [50.0, 26.0]
        assert err.max() < 0.03  # 6 sigma of the jitter
        w = np.full(n_alive, np.sqrt(slack))
        w[[0, -1]] = min(slack / space.fixed_array()[0, 2], np.sqrt(slack), 1.0)
        np.testing.assert_allclose(genes[:, 2], w, rtol=1e-12)
        assert ((genes[:, 3] >= 0.3) & (genes[:, 3] <= 0.8)).all()


def test_path_population_checks_its_shapes(space):
    from pdns_jax.design.genotype import path_population

    with pytest.raises(ValueError, match=r"\[P, C, 2\]"):
        path_population(jax.random.key(0), space, np.zeros((3, 2), int), np.zeros((3, 1, 2)), 4)
    with pytest.raises(ValueError, match=r"\[P, C, K, 2\]"):
        path_population(jax.random.key(0), space, np.zeros((3, 1, 2), int),
                        np.zeros((2, 1, 1, 2)), 4)
    with pytest.raises(ValueError, match="n_alive"):
        path_population(jax.random.key(0), space, np.zeros((3, 1, 2), int) + [0, 1],
                        np.zeros((3, 1, 0, 2)), 11)
    with pytest.raises(ValueError, match="boundary-condition nodes"):
        path_population(jax.random.key(0), space, np.zeros((3, 1, 2), int) + [0, 2],
                        np.zeros((3, 1, 0, 2)), 4)
