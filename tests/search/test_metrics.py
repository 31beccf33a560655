"""Metrics and test problems against pymoo and closed forms."""

import jax.numpy as jnp
import numpy as np
import pytest

import pdns_jax  # noqa: F401  (enables float64)
from pdns_jax.search.benchmark_problems import dtlz2, dtlz2_optimal_hypervolume, zdt1, zdt1_front
from pdns_jax.search.metrics import (
    hypervolume,
    igd,
    mean_pairwise_distance,
    nondominated_mask,
    occupied_cells,
)


def test_problems_match_pymoo():
    from pymoo.problems import get_problem

    x = np.random.default_rng(0).random((64, 30))
    np.testing.assert_allclose(zdt1(jnp.asarray(x)), get_problem("zdt1").evaluate(x), atol=1e-13)
    x = x[:, :12]
    ref = get_problem("dtlz2", n_var=12, n_obj=4).evaluate(x)
    np.testing.assert_allclose(dtlz2(jnp.asarray(x), 4), ref, atol=1e-13)


def test_hypervolume_closed_forms_and_pymoo():
    from pymoo.indicators.hv import HV

    assert hypervolume(np.array([[0.5, 0.5]]), [1.0, 1.0]) == pytest.approx(0.25)
    # a point outside the reference box, a NaN row and an infeasible row add nothing
    pts = np.array([[0.5, 0.5], [2.0, 0.1], [np.nan, 0.0], [0.0, 0.0]])
    assert hypervolume(pts, [1.0, 1.0], constraints=[0, 0, 0, 1]) == pytest.approx(0.25)
    assert hypervolume(np.empty((0, 2)), [1.0, 1.0]) == 0.0
    # the exact ZDT1 and DTLZ2 fronts approach their closed-form optima from below
    assert hypervolume(zdt1_front(2000), [1.1, 1.1]) == pytest.approx(1.21 - 1 / 3, abs=1e-3)
    u = np.abs(np.random.default_rng(1).normal(size=(400, 3)))
    f = u / np.linalg.norm(u, axis=1, keepdims=True)
    assert hypervolume(f, np.full(3, 1.1)) < dtlz2_optimal_hypervolume(3)
    np.testing.assert_allclose(hypervolume(f, np.full(3, 1.1)), HV(ref_point=np.full(3, 1.1))(f))


def test_igd_and_diversity():
    front = zdt1_front(200)
    assert float(igd(jnp.asarray(front), jnp.asarray(front))) == 0.0
    line = np.stack([np.linspace(0, 1, 50), np.zeros(50)], 1)
    shifted = np.concatenate([line + [0.0, 0.1], [[np.nan, 0.0]]])  # NaN rows are ignored
    assert float(igd(jnp.asarray(shifted), jnp.asarray(line))) == pytest.approx(0.1)
    d = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 8.0]])
    assert float(mean_pairwise_distance(jnp.asarray(d))) == pytest.approx((5 + 8 + 5) / 3)
    grid = jnp.asarray([[0.1, 0.1], [0.15, 0.12], [0.9, 0.9], [0.5, 0.1]])
    assert int(occupied_cells(grid, jnp.zeros(2), jnp.ones(2), bins=4)) == 3


def test_nondominated_mask():
    f = np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 1.0], [np.nan, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(nondominated_mask(jnp.asarray(f)), [1, 1, 0, 0, 1])
