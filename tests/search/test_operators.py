"""Selection and variation: shapes, bounds, masks, immutable boundary nodes, references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import ks_2samp

import pdns_jax  # noqa: F401  (enables float64)
from pdns_jax.design.genotype import DesignSpace, Population, random_population, validate_population
from pdns_jax.search.operators import (
    GraphVariation,
    RealVariation,
    add_node,
    cx_two_point,
    graph_variation,
    mutate_genes,
    polynomial_mutation,
    real_variation,
    remove_node,
    sbx,
    split_node,
)
from pdns_jax.search.selection import tournament


@pytest.fixture(scope="module")
def space():
    return DesignSpace.with_fixed_points(
        10, (0.0, 50.0, -18.0, 8.0), [(0.0, 8.0), (0.0, -6.0)], d_max=0.3, th_max=2.0
    )


@pytest.fixture(scope="module")
def pop(space):
    return random_population(jax.random.key(0), space, 64, 4)


def one(pop, i):
    return Population(pop.nodes[i], pop.alive[i])


# -------------------------------------------------------------------- selection


def test_tournament_winner_is_undominated_in_its_tournament():
    f = jnp.asarray(np.random.default_rng(0).random((20, 2)))
    key = jax.random.key(1)
    idx = np.asarray(tournament(key, f, n_select=500, kappa=3))
    k_draw, _ = jax.random.split(key)
    members = np.asarray(jax.random.randint(k_draw, (500, 3), 0, 20))
    fn = np.asarray(f)
    for w, mem in zip(idx, members, strict=True):
        assert w in mem
        for j in mem:
            assert not (np.all(fn[j] <= fn[w]) and np.any(fn[j] < fn[w]))


def test_tournament_pressure_and_randomness():
    # one dominant individual: with kappa=2 it wins every tournament it enters (~2/N of them)
    f = np.ones((10, 2))
    f[4] = 0.0
    f[7] = np.nan  # NaN never wins against a finite member
    g = np.zeros(10)
    g[2] = 1.0  # infeasible never wins against a feasible member
    idx = np.asarray(
        tournament(jax.random.key(2), jnp.asarray(f), jnp.asarray(g), n_select=20000, kappa=2)
    )
    freq = np.bincount(idx, minlength=10) / len(idx)
    assert freq[4] == pytest.approx(1 - 0.9**2, abs=0.015)
    assert freq[7] == pytest.approx(0.01, abs=0.005)  # only against itself
    assert freq[2] == pytest.approx(0.03, abs=0.007)  # against itself or the NaN row
    # mutually non-dominated members: a uniform random pick
    t = np.linspace(0, 1, 10)
    idx = np.asarray(tournament(jax.random.key(3), jnp.stack([t, 1 - t], 1), n_select=20000))
    np.testing.assert_allclose(np.bincount(idx, minlength=10) / 20000, 0.1, atol=0.015)


def test_tournament_bad_input():
    with pytest.raises(ValueError, match="kappa"):
        tournament(jax.random.key(0), jnp.zeros((4, 2)), n_select=3, kappa=0)
    with pytest.raises(ValueError, match="constraints"):
        tournament(jax.random.key(0), jnp.zeros((4, 2)), jnp.zeros(3), n_select=3)


# -------------------------------------------------------------------- graph operators


def assert_valid(children, space):
    validate_population(children, space)  # shapes, bounds, fixed rows alive and unchanged
    assert children.nodes.dtype == jnp.float64 and children.alive.dtype == bool


def test_cx_two_point_swaps_one_block_of_free_rows(space, pop):
    a, b = one(pop, 0), one(pop, 1)
    for s in range(30):
        ca, cb = cx_two_point(jax.random.key(s), a, b, space)
        from_b = np.all(np.asarray(ca.nodes) == np.asarray(b.nodes), axis=1)
        from_a = np.all(np.asarray(ca.nodes) == np.asarray(a.nodes), axis=1)
        assert (from_a | from_b).all()
        swapped = np.where(from_b & ~from_a)[0]
        if len(swapped):  # one contiguous block, never a fixed row
            assert swapped.min() >= space.n_fixed
            assert np.array_equal(swapped, np.arange(swapped.min(), swapped.max() + 1))
        # children are complementary: genes and alive flags are conserved row by row
        np.testing.assert_array_equal(
            np.sort(np.stack([ca.nodes, cb.nodes]), 0), np.sort(np.stack([a.nodes, b.nodes]), 0)
        )
        np.testing.assert_array_equal(ca.alive ^ cb.alive, a.alive ^ b.alive)
        np.testing.assert_array_equal(ca.alive[~from_a], b.alive[~from_a])


def test_gaussian_mutation_moves_one_alive_free_node(space, pop):
    x = one(pop, 2)
    for s in range(20):
        y = mutate_genes(jax.random.key(s), x, space, slice(0, 2), 0.1)
        changed = np.where((np.asarray(y.nodes) != np.asarray(x.nodes)).any(1))[0]
        assert len(changed) <= 1
        if len(changed):
            i = changed[0]
            assert i >= space.n_fixed and x.alive[i]
            np.testing.assert_array_equal(y.nodes[i, 2:], x.nodes[i, 2:])
        np.testing.assert_array_equal(y.alive, x.alive)
    y = mutate_genes(jax.random.key(0), x, space, slice(3, 4), 10.0)  # huge step: clipped
    assert (y.nodes >= 0).all() and (y.nodes <= 1).all()


def test_add_remove_split_counts(space, pop):
    x = one(pop, 3)
    n0 = int(x.alive.sum())
    assert int(add_node(jax.random.key(0), x, space).alive.sum()) == n0 + 1
    assert int(remove_node(jax.random.key(0), x, space).alive.sum()) == n0 - 1
    y = split_node(jax.random.key(4), x, space, 0.05)
    assert int(y.alive.sum()) == n0 + 1
    new = np.where(np.asarray(y.alive) & ~np.asarray(x.alive))[0][0]
    moved = np.where((np.asarray(y.nodes) != np.asarray(x.nodes)).any(1) & np.asarray(x.alive))[0]
    assert len(moved) == 1  # the split node
    i = moved[0]
    # the two halves sit diametrically opposite about the original position
    np.testing.assert_allclose((y.nodes[i, :2] + y.nodes[new, :2]) / 2, x.nodes[i, :2], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(y.nodes[i, :2] - y.nodes[new, :2]), 0.1, rtol=1e-12)
    np.testing.assert_array_equal(y.nodes[new, 2:], x.nodes[i, 2:])
    # full design: add and split do nothing; single free node: remove does nothing
    full = Population(x.nodes, jnp.ones_like(x.alive))
    np.testing.assert_array_equal(add_node(jax.random.key(1), full, space).alive, full.alive)
    np.testing.assert_array_equal(split_node(jax.random.key(1), full, space, 0.1).nodes, full.nodes)
    lone = Population(x.nodes, jnp.arange(space.n_max) < space.n_fixed + 1)
    np.testing.assert_array_equal(remove_node(jax.random.key(1), lone, space).alive, lone.alive)


def test_graph_variation_keeps_invariants(space, pop):
    cfg = GraphVariation(p_crossover=1.0, p_add=0.5, p_remove=0.5, p_split=0.5, p_position=1.0)
    var = jax.jit(graph_variation(space, cfg))
    x = pop
    for s in range(10):  # repeated application: errors would accumulate
        x = var(jax.random.key(s), x)
        assert_valid(x, space)
        assert x.nodes.shape == pop.nodes.shape
        assert ((x.alive & ~space.fixed_mask).sum(1) >= cfg.min_free_nodes).all()
    assert not np.array_equal(x.nodes, pop.nodes)
    counts = np.asarray(x.alive.sum(1))
    assert counts.min() < counts.max()  # structural mutations changed node counts
    # odd population size, same key same result
    odd = jax.tree_util.tree_map(lambda t: t[:7], pop)
    a, b = var(jax.random.key(9), odd), var(jax.random.key(9), odd)
    np.testing.assert_array_equal(a.nodes, b.nodes)
    assert a.nodes.shape == (7, space.n_max, 4)
    assert_valid(a, space)


def test_graph_variation_config_errors():
    with pytest.raises(ValueError, match="p_add"):
        GraphVariation(p_add=1.5)
    with pytest.raises(ValueError, match="sigma_w_d"):
        GraphVariation(sigma_w_d=-1.0)


# -------------------------------------------------------------------- real-vector operators


def test_sbx_and_pm_stay_in_bounds_and_keep_mean():
    xl, xu = jnp.zeros(6), jnp.asarray([1.0, 2.0, 1.0, 5.0, 1.0, 1.0])
    a = jnp.asarray([0.1, 1.9, 0.5, 0.0, 1.0, 0.3])
    b = jnp.asarray([0.9, 0.2, 0.5, 5.0, 0.0, 0.7])
    keys = jax.random.split(jax.random.key(0), 4000)
    c1, c2 = jax.vmap(lambda k: sbx(k, a, b, xl, xu, prob_var=1.0))(keys)
    for c in (c1, c2):
        assert (c >= xl).all() and (c <= xu).all()
    np.testing.assert_array_equal(c1[:, 2], 0.5)  # equal parents: nothing to cross
    # away from the bounds SBX is symmetric about the parents' mean
    np.testing.assert_allclose(np.mean((c1 + c2) / 2, 0)[np.array([0, 5])], [0.5, 0.5], atol=0.02)
    y = jax.vmap(lambda k: polynomial_mutation(k, a, xl, xu, prob_var=1.0))(keys)
    assert (y >= xl).all() and (y <= xu).all()
    interior = np.array([0, 1, 2, 5])  # at a bound, half the draws push outwards and are clamped
    assert (y[:, interior] != a[interior]).all()


def test_sbx_spread_matches_pymoo():
    from pymoo.operators.crossover.sbx import cross_sbx

    rng = np.random.default_rng(0)
    a, b = np.full(1, 0.4), np.full(1, 0.6)
    xl, xu = np.zeros(1), np.ones(1)
    X = np.tile(np.stack([a, b])[:, None, :], (1, 20000, 1))
    ref = cross_sbx(
        X, xl, xu, np.full((20000, 1), 15.0), 1.0, np.full((20000, 1), 0.5), random_state=rng
    )
    keys = jax.random.split(jax.random.key(1), 20000)
    c1, _ = jax.vmap(lambda k: sbx(k, jnp.asarray(a), jnp.asarray(b), xl, xu, prob_var=1.0))(keys)
    assert ks_2samp(np.asarray(c1[:, 0]), ref[0, :, 0]).pvalue > 1e-3
    # the check has power: a different distribution index is rejected
    c1w, _ = jax.vmap(
        lambda k: sbx(k, jnp.asarray(a), jnp.asarray(b), xl, xu, eta=5.0, prob_var=1.0)
    )(keys)
    assert ks_2samp(np.asarray(c1w[:, 0]), ref[0, :, 0]).pvalue < 1e-6


def test_pm_spread_matches_pymoo():
    from pymoo.operators.mutation.pm import mut_pm

    rng = np.random.default_rng(0)
    x = np.full((20000, 1), 0.2)
    ref = mut_pm(
        x, np.zeros(1), np.ones(1), np.full(20000, 20.0), np.ones(20000), False, random_state=rng
    )
    keys = jax.random.split(jax.random.key(2), 20000)
    y = jax.vmap(lambda k: polynomial_mutation(k, jnp.asarray(x[0]), 0.0, 1.0, prob_var=1.0))(keys)
    assert ks_2samp(np.asarray(y[:, 0]), ref[:, 0]).pvalue > 1e-3
    yw = jax.vmap(
        lambda k: polynomial_mutation(k, jnp.asarray(x[0]), 0.0, 1.0, eta=10.0, prob_var=1.0)
    )(keys)
    assert ks_2samp(np.asarray(yw[:, 0]), ref[:, 0]).pvalue < 1e-6


def test_real_variation_shapes_and_errors():
    var = jax.jit(real_variation(np.zeros(5), np.ones(5), RealVariation()))
    x = jax.random.uniform(jax.random.key(0), (11, 5))
    y = var(jax.random.key(1), x)
    assert y.shape == (11, 5) and (y >= 0).all() and (y <= 1).all() and not np.array_equal(x, y)
    with pytest.raises(ValueError, match="bounds"):
        real_variation(np.ones(3), np.zeros(3))
    with pytest.raises(ValueError, match="parents"):
        var(jax.random.key(1), jnp.zeros((4, 3)))
