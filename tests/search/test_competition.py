"""Competition fitness and truncation against brute-force NumPy references and hand-made fronts."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdns_jax  # noqa: F401  (enables float64)
from pdns_jax.search.competition import (
    _fitness,
    _prepare,
    competition_fitness,
    dominance_matrix,
    prune_most_crowded,
    truncate,
)


def ref_dominates(fj, gj, fi, gi):
    """Row j constraint-dominates row i (plain Python; the rules of the module docstring)."""
    ok_j = np.isfinite(fj).all() and np.isfinite(gj)
    ok_i = np.isfinite(fi).all() and np.isfinite(gi)
    if not ok_j:
        return False
    if not ok_i:
        return True
    vj, vi = max(gj, 0.0), max(gi, 0.0)
    if vj < vi:
        return True
    if vj > 0 or vi > 0:
        return False
    return bool(np.all(fj <= fi) and np.any(fj < fi))


def ref_fitness(f, d, k, g=None):
    f, d = np.asarray(f, float), np.asarray(d, float)
    g = np.zeros(len(f)) if g is None else np.asarray(g, float)
    d = np.where(np.isfinite(d), d, 0.0)
    out = np.full(len(f), np.inf)
    for i in range(len(f)):
        dist = sorted(
            np.linalg.norm(d[i] - d[j])
            for j in range(len(f))
            if ref_dominates(f[j], g[j], f[i], g[i])
        )
        if dist:
            out[i] = np.mean(dist[:k])
    return out


def random_case(seed, n, m, dim, *, ties=False):
    rng = np.random.default_rng(seed)
    f = rng.random((n, m))
    if ties:  # coarse grid: equal components, duplicate rows
        f = np.round(f * 3) / 3
    return f, rng.random((n, dim))


@pytest.mark.parametrize(
    "seed, n, m, dim, k", [(0, 40, 2, 3, 3), (1, 57, 4, 10, 5), (2, 33, 1, 2, 1)]
)
def test_matches_bruteforce(seed, n, m, dim, k):
    f, d = random_case(seed, n, m, dim)
    np.testing.assert_allclose(competition_fitness(f, d, k=k), ref_fitness(f, d, k), rtol=1e-12)


def test_ties_and_duplicates_match_bruteforce():
    f, d = random_case(3, 60, 3, 2, ties=True)
    d[10:20] = d[0]  # duplicate descriptors: distances exactly 0
    got = np.asarray(competition_fitness(f, d, k=4))
    np.testing.assert_allclose(got, ref_fitness(f, d, 4), rtol=1e-12, atol=0)
    assert np.isinf(got).sum() >= 1


def test_hand_made_front():
    # a, b non-dominated; c dominated by a only; e dominated by a, b, c; dup of a = a.
    f = np.array([[0.0, 1.0], [1.0, 0.0], [0.5, 1.5], [2.0, 2.0], [0.0, 1.0]])
    d = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0], [6.0, 8.0], [0.0, 0.0]])
    fit = np.asarray(competition_fitness(f, d, k=2))
    assert np.isinf(fit[[0, 1, 4]]).all()  # equal rows do not dominate each other
    assert fit[2] == pytest.approx(1.0)  # dominated by rows 0 and 4, both at distance 1, k=2
    # row 3 dominated by all four others: distances 10, 5, sqrt(36+49), 10
    assert fit[3] == pytest.approx((5 + np.sqrt(85)) / 2)
    # k larger than the dominating set: the mean over those that do
    fit9 = np.asarray(competition_fitness(f, d, k=9))
    assert fit9[2] == pytest.approx(1.0)
    assert fit9[3] == pytest.approx((10 + 5 + np.sqrt(85) + 10) / 4)


def test_nonfinite_objectives_rank_worst():
    f = np.array([[0.0, 0.0], [np.nan, 0.0], [5.0, 5.0], [np.inf, -np.inf], [-np.inf, -1.0]])
    d = np.array([[0.0], [1.0], [2.0], [np.nan], [4.0]])
    fit = np.asarray(competition_fitness(f, d, k=1))
    assert np.isfinite(fit[[1, 2, 3, 4]]).all()
    assert np.isinf(fit[0])
    # the NaN row (1) and the +-inf rows are dominated by every finite row
    dom = np.asarray(dominance_matrix(jnp.asarray(f)))
    assert dom[1, [0, 2]].all() and dom[3, [0, 2]].all() and dom[4, [0, 2]].all()
    assert not dom[[0, 2]][:, [1, 3, 4]].any()  # invalid rows dominate nothing
    np.testing.assert_allclose(fit, ref_fitness(f, d, 1))
    assert not np.isnan(fit).any()
    # a NaN row never pushes out a finite one
    kept, _ = truncate(jnp.asarray(f), jnp.asarray(np.nan_to_num(d)), None, 2, k=1)
    assert set(np.asarray(kept).tolist()) == {0, 2}


def test_all_nonfinite_gives_inf_not_nan():
    f = np.full((4, 2), np.nan)
    fit = np.asarray(competition_fitness(f, np.zeros((4, 3)), k=2))
    assert np.isinf(fit).all()


def test_constraint_domination_matches_bruteforce():
    f, d = random_case(4, 50, 2, 3)
    g = np.random.default_rng(4).normal(size=50)  # about half infeasible
    g[:5] = 0.0  # on the boundary: feasible
    got = competition_fitness(f, d, k=3, constraints=g)
    np.testing.assert_allclose(got, ref_fitness(f, d, 3, g), rtol=1e-12)
    # infeasible rows are dominated by every feasible row
    dom = np.asarray(dominance_matrix(jnp.asarray(f), jnp.asarray(g)))
    feas = g <= 0
    assert dom[np.ix_(~feas, feas)].all() and not dom[np.ix_(feas, ~feas)].any()


@pytest.mark.parametrize("chunk", [1, 7, 64])
def test_chunking_does_not_change_result(chunk):
    f, d = random_case(5, 50, 3, 4)
    args = _prepare(jnp.asarray(f), jnp.asarray(d), None)
    full = jax.jit(functools.partial(_fitness, k=3, chunk=50))(*args)
    part = jax.jit(functools.partial(_fitness, k=3, chunk=chunk))(*args)
    np.testing.assert_allclose(full, part, rtol=1e-14)  # fusion may change the last bit


def test_single_objective_is_dns():
    # m = 1: dominating set = strictly fitter individuals (original Dominated Novelty Search)
    rng = np.random.default_rng(6)
    f = rng.integers(0, 5, size=(30, 1)).astype(float)
    d = rng.random((30, 2))
    got = np.asarray(competition_fitness(f, d, k=3))
    for i in range(30):
        fitter = np.where(f[:, 0] < f[i, 0])[0]
        want = (
            np.sort(np.linalg.norm(d[fitter] - d[i], axis=1))[:3].mean() if len(fitter) else np.inf
        )
        assert got[i] == pytest.approx(want)


def test_jit_vmap_and_float32():
    f, d = random_case(7, 3 * 20, 2, 3)
    fb, db = f.reshape(3, 20, 2), d.reshape(3, 20, 3)
    batched = jax.vmap(lambda a, b: competition_fitness(a, b, k=2))(fb, db)
    for b in range(3):
        np.testing.assert_allclose(batched[b], ref_fitness(fb[b], db[b], 2), rtol=1e-12)
    f32 = competition_fitness(f.astype(np.float32), d.astype(np.float32), k=2)
    assert f32.dtype == jnp.float32
    np.testing.assert_allclose(f32, ref_fitness(f, d, 2), rtol=1e-5)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: competition_fitness(np.zeros(5), np.zeros((5, 2))), "2-D"),
        (lambda: competition_fitness(np.zeros((5, 2)), np.zeros((4, 2))), "same N"),
        (lambda: competition_fitness(np.zeros((5, 2)), np.zeros((5, 2)), k=0), "k must"),
        (lambda: competition_fitness(np.zeros((5, 2)), np.zeros((5, 2)), k=2.0), "k must"),
        (
            lambda: competition_fitness(
                np.zeros((5, 2)), np.zeros((5, 2)), constraints=np.zeros(4)
            ),
            "constraints",
        ),
        (lambda: truncate(jnp.zeros((5, 2)), jnp.zeros((5, 2)), None, 6), "n_keep"),
    ],
)
def test_bad_input(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def ref_prune(d, mask, n_keep, k):
    """Greedy removal of the most crowded member, recomputed from scratch every step."""
    alive = list(np.where(mask)[0])
    while len(alive) > n_keep:
        crowd = []
        for i in alive:
            dist = sorted(np.linalg.norm(d[i] - d[j]) for j in alive if j != i)
            crowd.append(np.mean(dist[:k]) if dist else np.inf)
        alive.pop(int(np.argmin(crowd)))  # first index on ties, as the kernel
    out = np.zeros(len(d), bool)
    out[alive] = True
    return out


@pytest.mark.parametrize("seed, n_keep, k", [(0, 10, 3), (1, 25, 1), (2, 3, 5)])
def test_prune_matches_greedy_reference(seed, n_keep, k):
    rng = np.random.default_rng(seed)
    d = rng.random((60, 3))
    mask = rng.random(60) < 0.8
    got = prune_most_crowded(jnp.asarray(d), jnp.asarray(mask), n_keep, k=k)
    np.testing.assert_array_equal(got, ref_prune(d, mask, n_keep, k))


def test_prune_keeps_spread_points():
    # a tight cluster plus two far points: the far points survive, the cluster is thinned
    d = np.concatenate([np.random.default_rng(0).normal(0, 0.01, (10, 2)), [[5, 5], [-5, 5]]])
    got = np.asarray(prune_most_crowded(jnp.asarray(d), jnp.ones(12, bool), 4, k=2))
    assert got.sum() == 4 and got[10] and got[11]


def test_truncate_order_and_elitism():
    rng = np.random.default_rng(8)
    f = rng.random((40, 2))
    d = rng.random((40, 3))
    g = np.where(rng.random(40) < 0.25, rng.random(40), -1.0)
    f[3] = np.nan
    kept, fit = truncate(jnp.asarray(f), jnp.asarray(d), jnp.asarray(g), 20, k=3)
    kept = np.asarray(kept)
    assert len(set(kept.tolist())) == 20
    np.testing.assert_allclose(fit, ref_fitness(f, d, 3, g), rtol=1e-12)
    valid = np.isfinite(f).all(1)
    feas = (g <= 0) & valid
    front = feas & np.isinf(ref_fitness(f, d, 3, g))
    assert front.sum() < 20
    assert set(np.where(front)[0]) <= set(kept.tolist())  # elitism while the front fits
    # survival order: feasible rows by decreasing fitness, then infeasible by violation
    n_feas = min(20, feas.sum())
    assert feas[kept[:n_feas]].all()
    fk = np.asarray(fit)[kept[:n_feas]]
    assert all(a >= b for a, b in zip(fk[:-1], fk[1:], strict=True))
    rest = kept[n_feas:]
    assert (np.diff(np.maximum(g[rest], 0)) >= 0).all() and 3 not in kept


def test_truncate_front_larger_than_n_uses_tiebreak():
    # 30 points on a line front x + y = 1: all non-dominated; keep 10 spread ones
    t = np.sort(np.random.default_rng(9).random(30))
    f = np.stack([t, 1 - t], 1)
    kept, fit = truncate(jnp.asarray(f), jnp.asarray(f), None, 10, k=2)
    assert np.isinf(fit).all()
    want = ref_prune(f, np.ones(30, bool), 10, 2)
    assert set(np.asarray(kept).tolist()) == set(np.where(want)[0])
    assert 0 in set(np.asarray(kept).tolist()) and 29 in set(np.asarray(kept).tolist())


def test_small_exhaustive_dominance():
    # every 3-point configuration on a 2x2 grid of objective values
    grid = [np.array(p, float) for p in itertools.product([0, 1], repeat=2)]
    for rows in itertools.product(range(4), repeat=3):
        f = np.stack([grid[r] for r in rows])
        dom = np.asarray(dominance_matrix(jnp.asarray(f)))
        want = [[ref_dominates(f[j], 0.0, f[i], 0.0) for j in range(3)] for i in range(3)]
        np.testing.assert_array_equal(dom, want)


def test_tiebreak_in_objective_space():
    rng = np.random.default_rng(10)
    t = np.sort(rng.random(25))
    f = np.stack([t, 1 - t], 1)  # all non-dominated
    d = rng.random((25, 3))  # unrelated descriptors
    kept, _ = truncate(
        jnp.asarray(f),
        jnp.asarray(d),
        None,
        8,
        k=2,
        tiebreak_space="objectives",
        keep_extremes=False,
    )
    assert set(np.asarray(kept).tolist()) == set(np.where(ref_prune(f, np.ones(25, bool), 8, 2))[0])
    kept_d, _ = truncate(jnp.asarray(f), jnp.asarray(d), None, 8, k=2, keep_extremes=False)
    assert set(np.asarray(kept_d).tolist()) == set(
        np.where(ref_prune(d, np.ones(25, bool), 8, 2))[0]
    )
    with pytest.raises(ValueError, match="tiebreak_space"):
        truncate(jnp.asarray(f), jnp.asarray(d), None, 8, tiebreak_space="genes")


def test_keep_extremes_protects_per_objective_best():
    # the best point in f1 sits in a tight cluster: crowding alone would remove it
    t = np.concatenate([[0.0, 0.001, 0.002, 0.003], np.linspace(0.2, 1.0, 10)])
    f = np.stack([t, 1 - t], 1)
    args = (jnp.asarray(f), jnp.asarray(f), None, 6)
    plain = set(np.asarray(truncate(*args, k=1, keep_extremes=False)[0]).tolist())
    kept = set(np.asarray(truncate(*args, k=1)[0]).tolist())
    assert 0 not in plain and {0, 13} <= kept


def test_epsilon_step_removes_dominance_resistant_point():
    # p = (0.095, 2.0) is non-dominated only through a 0.005 lead in f1; it is isolated, so
    # crowding alone keeps it; the epsilon step (1% of the front's range) removes it first
    t = np.linspace(0.1, 1.0, 12)
    f = np.concatenate([np.stack([t, 1 - t], 1), [[0.095, 2.0]]])
    args = (jnp.asarray(f), jnp.asarray(f), None, 8)
    plain = np.asarray(truncate(*args, keep_extremes=False)[0])
    eps = np.asarray(truncate(*args, keep_extremes=False, epsilon=0.01)[0])
    assert 12 in plain and 12 not in eps
    assert np.isinf(np.asarray(competition_fitness(f, f))).all()  # all non-dominated


@pytest.mark.parametrize("n_dup", [6, 15, 40])
def test_prune_update_tiers_match_reference(n_dup):
    # n_dup identical points: a removal changes the neighbours of all of them, which exercises
    # the small (2k+2), large (8k) and full-recompute update paths for k = 3
    rng = np.random.default_rng(n_dup)
    d = np.concatenate([np.full((n_dup, 10), 0.5), rng.random((50, 10))])
    got = prune_most_crowded(jnp.asarray(d), jnp.ones(len(d), bool), 20, k=3)
    np.testing.assert_array_equal(got, ref_prune(d, np.ones(len(d), bool), 20, 3))
